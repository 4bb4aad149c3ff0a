"""groundstation: swarm monitor, recorder, report and mission launcher."""
