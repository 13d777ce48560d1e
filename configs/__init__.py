"""Default configurations (TOML), installed as ``tmskills.configs``."""
