"""The 3D front end (viser): sequence browser, calibration overlay, ground-truth map, trajectory
comparison. Start it with `web.viewer.app.start_viewer(ViewerSettings(...))` or `lidarbench view`;
importing this package is cheap (viser is imported by web.viewer.app)."""
