"""The suite runs in float64, as the CLI does (mdann itself never flips the flag on import)."""

import jax

jax.config.update("jax_enable_x64", True)
