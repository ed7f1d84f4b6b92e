"""The shipped configuration: gains, scenarios, sweeps and tuning specs (TOML)."""
