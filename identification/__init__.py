"""Identification of the MRHS plant from experiment logs (filled in by the fitting work)."""
