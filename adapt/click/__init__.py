"""The browser page on which a person clicks the landmarks of scans."""
