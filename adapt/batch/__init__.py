"""Batch runs over folders of scans: the runner (workers, manifest, resume, QC) and the report
page."""
