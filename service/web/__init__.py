"""The dashboard: HTML pages with Plotly charts (``routes``), and every figure lo-bench draws (``figures``)."""
