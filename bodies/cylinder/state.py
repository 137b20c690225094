"""Layout of the compiled step's arrays: the rows of the cylinder state table and the names of
the step constants (one table and one vector, so the compiled step takes two arrays).
"""
from __future__ import annotations


# rows of the state table st[row][k] (k = firing-order index); one table so the compiled
# step takes a single array
_M, _TK, _V, _P, _PPEAK, _TPORT, _TPORT_T = 0, 1, 2, 3, 4, 5, 6       # gas and port-gas state
_ARMED, _BURNING, _XB, _QCYC, _QNEW, _QREQ = 7, 8, 9, 10, 11, 12       # combustion
_W, _QW, _QC, _HIN, _HEX, _HBB, _MIN, _MEX, _MBB = 13, 14, 15, 16, 17, 18, 19, 20, 21   # bookkeeping
_OUT = 22                              # T_P, T_I, T_F, T_ERT of the last evaluation
_DER = 23                              # dT_ERT/dtheta (gas frozen), dT_ERT/domega at the last evaluation;
                                       # [2]: sub-steps done by the last _advance_sub call
_N_ROWS = 24

# step constants kc[i], in this order (CylinderEngine._setup_step_constants builds the vector)
_KC_NAMES = (
    "phi0", "lam", "lam2", "lam3", "r", "l_rod", "Ap", "Vc", "R", "cv", "g", "gm1",
    "cp", "gR", "k_psi", "inv_g", "pr_crit", "psi_crit",
    "hoh_C", "stroke_pi", "hoh_v0", "A0", "A1", "Tw", "ht_on",
    "cdA_bb", "p_cc", "sq_bb", "gRT_bb", "bb_on",
    "ivo", "i_dur", "i_k", "evo", "e_dur", "e_k", "closed_lo", "closed_hi",
    "i_cl", "i_port", "e_cl", "e_port",
    "p_man", "T_man", "sq_man", "gRT_man", "cpT_man", "p_exh", "pV_port", "tau_port",
    "soc", "burn", "wiebe_a", "wiebe_m1", "wiebe_norm", "m2_rec", "ert",
    "fr_fine_max", "fr_fine_dw", "fr_coarse_max", "fr_coarse_dw", "fr_coarse_0")
_N_KC = len(_KC_NAMES)                 # the friction tables follow: fine from _N_KC, coarse from kc[fr_coarse_0]
