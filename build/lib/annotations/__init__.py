"""annotations: EISeg annotations in, training masks out (``mafs annotations convert``)."""
