"""Identification of a chair's drive model from excitation experiments."""
