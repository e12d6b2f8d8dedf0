"""Fleet telemetry for people: a Rerun view (:mod:`companion.telemetry.rerun_view`, the viewer
edge) over pure scene geometry (:mod:`companion.telemetry.scene`). Importing this package
imports neither."""
