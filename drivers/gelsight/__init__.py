"""The GelSight Mini: a tactile sensor (a gel pad filmed by a camera, a grid of dark markers printed on it)."""
