"""Configuration for sonar (see fishtrack.config)."""

__all__: list[str] = []
