"""The seed paper's reported numbers (Huang & Ding 2024, Tables 1–3), printed beside ours.

Each entry is ``(mean, std)`` where ``±`` is read as the spread over the 100 test trajectories
(our reading; the paper does not say). Nothing here is used in a computation: these are the values we compare against.
"""

from __future__ import annotations

TABLE_1 = {  # coupled pendulum, m1 = 100, m2 = m3 = 1, k = 10
    "node": {"mse_q": (2.353e-01, 1.063e-01), "mse_e": (6.922e02, 6.891e02)},
    "mechanics-nn": {"mse_q": (4.727e-02, 7.575e-03), "mse_e": (1.306e01, 8.625e00)},
    "clnn": {"mse_q": (4.343e-02, 8.331e-03), "mse_e": (2.490e00, 1.426e00)},
    # the body text gives 2.590e-3 for MDANN's MSE_E; the table (used here) 2.590e-2
    "mdann": {"mse_q": (3.214e-02, 1.132e-02), "mse_e": (2.590e-02, 1.366e-02)},
}

TABLE_2 = {  # double pendulum, m1 = 1, m2 = 100
    "node": {"mse_q": (7.777e01, 3.742e01), "mse_e": (7.077e05, 3.868e05)},
    "mechanics-nn": {"mse_q": (7.132e00, 1.315e01), "mse_e": (1.970e05, 4.908e05)},
    "clnn": {"mse_q": (1.345e-01, 2.838e-02), "mse_e": (5.453e01, 4.340e01)},
    "mdann": {"mse_q": (9.638e-02, 6.056e-02), "mse_e": (5.091e-01, 5.553e-01)},
}

TABLE_3 = {  # scissor mast: maximum target-speed error, constraint error, maximum height (m)
    5: {"speed_error": 1e-5, "constraint_error": 8.5e-8, "max_height": 5.65},
    10: {"speed_error": 1e-5, "constraint_error": 9.2e-7, "max_height": 11.31},
    15: {"speed_error": 1e-5, "constraint_error": 4.3e-7, "max_height": 16.97},
}

STIFFNESS_CLAIMS = (
    "Figure 7 gives no numbers; its claims: the energy error grows with m2, and MDANN is best at every mass."
)

REPORTED = {"table1": TABLE_1, "table2": TABLE_2}
