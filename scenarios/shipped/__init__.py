"""The scenarios shipped with the testbed, one TOML file each (``load_scenario(NAME)``)."""
