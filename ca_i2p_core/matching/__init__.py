"""Coarse (mutual top-k or GOS optimal transport) and fine matching."""
