"""Flight simulator: trajectories, sensors, GNSS, camera renderer."""
