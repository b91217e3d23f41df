"""The simulator: textured 3-D worlds, a pinhole renderer, simulated vehicles and scenarios."""
