"""Rerun recordings of flights, evaluations and training runs (`recorder`)."""
