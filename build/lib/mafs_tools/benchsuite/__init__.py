"""``mafs bench``: named suites of simulated routes x methods x seeds -> the paper's Table II.

The floor between the CLI and the algorithm packages: it drives the library
(:func:`mafs_tools.osm.build_map_dir`, :func:`mafs_tools.simulate.route.simulate_route`,
:func:`localization.run.localize_route`) and never the command line. ``suites`` defines
the scenarios, ``harness`` runs them, ``tables`` turns runs into Table II.
"""
