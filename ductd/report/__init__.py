"""``ductd report RUN_DIR``: the inspection report of a run, one self-contained HTML page.

``rundir`` reads and validates the run folder, ``render`` draws the pictures (Pillow),
``where`` cuts the map into regions with their video spans, ``page`` assembles the HTML,
``commands`` is the command line.
"""
