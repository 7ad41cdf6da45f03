"""Configuration: parameter specifications, scenario files and the package's data files."""
