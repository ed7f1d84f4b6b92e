"""Configuration files (TOML) as typed, strict pydantic models: the shared
strict base and file hygiene (`base`), gains (`gains`), scenarios
(`scenario`), sweeps (`sweep`) and tuning specs (`tune`). Unknown keys and
out-of-range values are one-line `ConfigError`s naming the file and key."""
