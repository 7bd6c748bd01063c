"""Celery workers that run lo-bench jobs."""
