"""The rig console: its process, pages, tuning, plots, pole map, live view, scene, stick, video,
calibration, status and its link to the rig."""
