"""Scan ingestion: scan folders and their readers, meshing into the target mesh F*, hole
filling, and the scanner simulator."""
