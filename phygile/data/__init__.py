"""Motion data: the canonical motion record, real-format readers, ingest, the procedural library."""
