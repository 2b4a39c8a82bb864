"""The filter's models, kept apart from its loop: motion (prediction) and measurement."""
