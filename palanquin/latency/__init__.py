"""Network latency against the sampling time: an impairment relay, probes, a model, a sweep.

- :mod:`palanquin.latency.relay` — user-space TCP/UDP relay adding delay, jitter and loss
  between Zenoh sessions, where netem would sit (this kernel has none).
- :mod:`palanquin.latency.probe` — :class:`ProbeResponder` (embedded in every service's loop)
  and :class:`Prober` (one probe per T_s per link; RTT, loss, NTP-style clock offsets).
- :mod:`palanquin.latency.model` — the predicted per-step critical path of SDMPC and IDMPC.
- :mod:`palanquin.latency.report` — results.csv, summary.json, pictures, shortest-T_s statements.
- :mod:`palanquin.latency.sweep` — the swarm run for every combination of scheme, T_s, delay,
  jitter and loss.
- :mod:`palanquin.latency.plate` — full plate_transport runs through lossy links against the
  loss-free ones (docs/results.md, "Lossy links").

docs/latency.md describes the tool, the relay's model and the CSV columns.
"""
