"""The cache on disk and the file formats simcore reads and writes (no solver code here)."""
