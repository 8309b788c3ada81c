"""The input edge: strict YAML loaders that build the core's frozen dataclasses."""
