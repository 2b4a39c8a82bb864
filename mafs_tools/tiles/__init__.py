"""Georeferenced maps from XYZ tiles (URL template, folder, MBTiles) and orthophotos.

``sources``: where tiles come from; ``download``: HTTP fetching into an on-disk cache;
``stitch``: streaming mosaic into a GeoTIFF; ``geotiff``: GeoTIFF I/O, reprojection and
corner placement; ``build``: the ``map/`` directory builders behind ``mafs tiles``.
"""
