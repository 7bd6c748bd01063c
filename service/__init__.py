"""The lo-bench service: API, database and the ablation runner."""
