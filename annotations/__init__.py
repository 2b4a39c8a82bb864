"""annotations: EISeg annotations in, training masks out."""
