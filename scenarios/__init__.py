"""The bundled scenarios: one YAML file per case of the paper (§5)."""
