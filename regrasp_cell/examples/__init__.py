"""Worked examples of the framework (docs/architecture.md): `pick_survey`, a minimal cell."""
