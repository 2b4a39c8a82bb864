"""Synthetic flights over a semantic map (``mafs simulate``).

``trajectory`` makes the flight, ``world`` what the ground really looks like today,
``render`` what a nadir camera sees of it, ``disagreement`` how a segmenter and the
drone's sensors get it wrong, and ``route`` writes it all as a route directory.
"""
