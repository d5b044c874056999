"""perp: reproduce and extend PeRP (personalized residual policies for traffic advisory)."""

__version__ = "0.1.0"
