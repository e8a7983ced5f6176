"""SpatioCoupled bench pipeline: twin, curation, SpatioCoupledNet, control, bench."""

__version__ = "0.1.0"
