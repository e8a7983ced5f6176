"""Data: babbling policies, curation, feature tables."""
