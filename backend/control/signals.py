"""The reference vector, tabled once (name, unit, range, index), beside the plant's tables.

=====  ==========  ======  ============  =============================================
index  name        unit    range         used by
=====  ==========  ======  ============  =============================================
0      p_c         rad     [-0.6, 0.6]   pd (pitch loop, added to the travel loop), lqr, lqr_i
1      edot_c      rad/s   [-1, 1]       lqr, lqr_i
2      e_c         rad     [-1.2, 1.2]   pd with the elevation PID
3      lamdot_c    rad/s   [-2, 2]       pd travel loop
4      vs_ff       V       [-10, 10]     feedforward, pd with joystick elevation: V_s - V_s*
5      vd_ff       V       [-10, 10]     feedforward: V_d
=====  ==========  ======  ============  =============================================

The ranges bound what a command may carry at all; the rig's soft limits
(:mod:`backend.control.safety`) then clip it to what that rig can fly.
"""

from plant.signals import Signal, SignalTable

REFERENCE = SignalTable("reference", (
    Signal("p_c", "rad", -0.6, 0.6, "p_c", "pitch reference"),
    Signal("edot_c", "rad/s", -1.0, 1.0, "ė_c", "elevation-rate reference"),
    Signal("e_c", "rad", -1.2, 1.2, "e_c", "elevation reference"),
    Signal("lamdot_c", "rad/s", -2.0, 2.0, "λ̇_c", "travel-rate reference"),
    Signal("vs_ff", "V", -10.0, 10.0, "V_s,ff", "feed-forward voltage sum less V_s*"),
    Signal("vd_ff", "V", -10.0, 10.0, "V_d,ff", "feed-forward voltage difference"),
))
REFERENCE_NAMES = REFERENCE.names
R_PC, R_EDOTC, R_EC, R_LAMDOTC, R_VS, R_VD = (REFERENCE.index(n) for n in REFERENCE_NAMES)
# which reference entries each mode follows (the console draws only these)
MODE_REFERENCES: dict[str, tuple[str, ...]] = {
    "feedforward": ("vs_ff", "vd_ff"),
    "pd": ("p_c", "e_c", "lamdot_c", "vs_ff"),
    "lqr": ("p_c", "edot_c"),
    "lqr_i": ("p_c", "edot_c"),
}
