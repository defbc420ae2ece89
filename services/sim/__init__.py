"""The simulator: a wheelchair in a textured, rough world, on the keys a vehicle's drivers use."""
