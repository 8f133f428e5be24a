"""Evaluation: trajectory metrics (``metrics``) and the reports built from them."""
