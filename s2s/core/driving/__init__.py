"""The data-collection driver: a seeded maneuver library, a human-like tracking controller, and a
supervisor that keeps the car in its arena and resets it after a spin or an exit. It talks to the
simulator only through :class:`s2s.core.sim.Simulator`."""
