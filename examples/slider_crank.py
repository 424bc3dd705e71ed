"""A slider-crank in Cartesian coordinates: a system of your own for mdann.

Two point masses in the vertical plane: the crank pin ``A`` turns on a circle of radius ``crank``
about the origin, the slider ``B`` runs along the horizontal line through the origin, and a massless
rod of length ``rod`` joins them. Ground, crank, rod and slider close one loop, so the three
constraints leave one degree of freedom (the crank angle). A spring of stiffness ``stiffness`` pulls
the slider towards ``x = rod``; gravity acts on the crank pin.

    mdann simulate examples/slider_crank.py:slider_crank --out data/slider --param stiffness=40
    mdann train clnn --data data/slider --out runs/slider-clnn

``rod > crank`` keeps the rod from locking: the slider then reaches every crank angle, and the
constraint Jacobian has full rank everywhere.
"""

import jax
import jax.numpy as jnp

import mdann


def slider_crank(
    crank: float = 0.5,
    rod: float = 1.2,
    crank_mass: float = 1.0,
    slider_mass: float = 2.0,
    stiffness: float = 20.0,
    g: float = 9.81,
) -> mdann.systems.CustomSystem:
    """The slider-crank; every parameter can be set with ``--param NAME=VALUE``."""
    if not 0 < crank < rod:
        raise mdann.ConfigurationError(f"the rod must be longer than the crank, got crank {crank} and rod {rod}")

    def potential(q):
        pin, slider = q
        return crank_mass * g * pin[1] + 0.5 * stiffness * (slider[0] - rod) ** 2

    def constraints(q, t):
        pin, slider = q
        return jnp.stack([pin @ pin - crank**2, slider[1], (slider - pin) @ (slider - pin) - rod**2])

    def positions(angle):
        pin = crank * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
        slider_x = pin[0] + jnp.sqrt(rod**2 - pin[1] ** 2)
        return jnp.stack([pin, jnp.stack([slider_x, jnp.zeros_like(slider_x)])])

    def initial_state(key):
        """A crank angle uniform on the circle and an angular rate of 2 rad/s spread, mapped exactly
        onto the constraints (the rate through the position map's derivative)."""
        angle_key, rate_key = jax.random.split(key)
        dtype = jnp.result_type(float)
        angle = jax.random.uniform(angle_key, (), dtype, -jnp.pi, jnp.pi)
        rate = 2.0 * jax.random.normal(rate_key, (), dtype)
        return jax.jvp(positions, (angle,), (rate,))

    return mdann.systems.CustomSystem(
        mass=[crank_mass, slider_mass], dim=2, potential=potential, constraints=constraints, initial_state=initial_state
    )
