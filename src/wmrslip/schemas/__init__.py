"""The JSON Schemas of the configuration files (editors validate and complete TOML with them)."""
