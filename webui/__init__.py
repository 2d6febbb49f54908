"""Web UI: a viser 3D scene, the browser virtual stylus, controls and plots. Holds no control law."""
