"""``mafs run``: frame sources, motion sources, fix sinks, and the session that joins
them to the online loop (:mod:`localization.online`)."""
