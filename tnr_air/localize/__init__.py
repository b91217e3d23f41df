"""Localisation along the taught route: a particle filter over the distance travelled (metres)."""

from tnr_air.localize.particle_filter import Estimate, LocalizationMode, ParticleFilter

__all__ = ["Estimate", "LocalizationMode", "ParticleFilter"]
