"""Recording, watching and replaying a fleet: MCAP files, a live Foxglove view, replay onto Zenoh.

Top layer (``palanquin/``): everything here decodes with :mod:`contract.wire` and talks to the
fleet through :mod:`contract.bus`; nothing below imports it. See docs/recording.md.
"""
