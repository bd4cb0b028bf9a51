"""Observation: live dashboard, reports, recordings and their export formats."""
