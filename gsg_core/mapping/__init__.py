"""Mapping: the per-frame algorithm (association, densification, optimisation, pruning) and
pose tracking against the map."""
