"""Studies over many runs: seed batches, their records, tables and statistics."""
