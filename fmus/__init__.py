"""FMI 2.0 adapters (pythonfmu) of the components, and the FMU build."""
