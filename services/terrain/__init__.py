"""The terrain service: camera frames to costmaps with live-swappable backends."""
