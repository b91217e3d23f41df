"""Evaluation of the vision core on image sets."""
