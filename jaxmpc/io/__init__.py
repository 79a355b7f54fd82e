"""Input and output: the one schema validator, TOML, parameter and gains files, results folders."""
