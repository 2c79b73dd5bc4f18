"""Session configs: pydantic models, YAML layering and overrides."""
