"""mamihoi: MaMi-HOI human-object interaction synthesis by diffusion."""

__version__ = "0.1.0"
