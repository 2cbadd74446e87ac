"""mcfx: depth for hand-held video with moving people, and effects that use it."""

__version__ = "0.1.0"
