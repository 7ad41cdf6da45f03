"""Analysis of recorded runs: series, metrics, figures and the report (one module each)."""
