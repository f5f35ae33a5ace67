"""Learned object-motion predictors (KDE + PSO, MLP) and the kinematic optimiser."""

__all__: list[str] = []
