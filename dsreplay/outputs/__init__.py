"""Outputs layer: results.json and Parquet, the rerun recording, HTML reports, sweeps."""
