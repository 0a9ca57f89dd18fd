"""The reference vector, tabled once (name, unit, range, index), beside the plant's tables.

=====  ==========  ======  ============  =============================================
index  name        unit    range         what
=====  ==========  ======  ============  =============================================
0      p_c         rad     [-0.6, 0.6]   pitch (PD: added to the travel loop's)
1      edot_c      rad/s   [-1, 1]       elevation rate
2      e_c         rad     [-1.2, 1.2]   elevation (PD's elevation PID)
3      lamdot_c    rad/s   [-2, 2]       travel rate (PD's travel loop)
4      vs_ff       V       [-10, 10]     feed-forward V_s - V_s* (PD: joystick elevation)
5      vd_ff       V       [-10, 10]     feed-forward V_d
=====  ==========  ======  ============  =============================================

Which mode follows which entries is tabled in :mod:`backend.control.modes`.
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
