"""The suite runs in float64 with the persistent compilation cache, as the CLI does
(mdann itself never changes JAX's settings on import)."""

from mdann import runtime

runtime.configure()
