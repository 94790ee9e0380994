"""Configuration: the one parameter schema, parameter files, the composition of an experiment
and the factory from validated parameters to the core objects."""
