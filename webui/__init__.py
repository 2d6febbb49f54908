"""Web UI: a viser 3D scene, the browser virtual stylus, controls and plots; no control law."""
