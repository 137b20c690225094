"""Layout of the compiled step's arrays: the rows of the cylinder state table and the step
constants (one table and one vector, so the compiled step takes two arrays), each declared once
(:class:`bodies.layout.Layout`).
"""
from __future__ import annotations

from bodies.layout import Layout

#: rows of the state table st[row][k] (k = firing-order index); one table so the compiled step
#: takes a single array
ROWS = Layout("cylinder_rows", [
    "m", "T", "V", "P", "p_peak", "T_port", "t_port",     # gas and port-gas state
    "armed", "burning", "xb", "q_cycle", "q_new", "q_req",  # combustion
    "W", "Q_wall", "Q_comb", "H_in", "H_ex", "H_bb", "m_in", "m_ex", "m_bb",   # bookkeeping
    "out",        # T_P, T_I, T_F, T_ERT of the last evaluation
    "der"])       # dT_ERT/dtheta (gas frozen), dT_ERT/domega at the last evaluation;
#                   [2]: sub-steps done by the last _advance_sub call
ROW = ROWS.index
(_M, _TK, _V, _P, _PPEAK, _TPORT, _TPORT_T, _ARMED, _BURNING, _XB, _QCYC, _QNEW, _QREQ, _W, _QW, _QC, _HIN, _HEX,
 _HBB, _MIN, _MEX, _MBB, _OUT, _DER) = ROW      # the names the engine class and its views use
_N_ROWS = ROWS.size

#: the step constants kc (CylinderEngine._setup_step_constants builds the vector by these names),
#: then the friction tables: fine from the tail's start, coarse from kc[fr_coarse_0]
KC = Layout("step_constants", [
    "phi0", "lam", "lam2", "lam3", "r", "l_rod", "Ap", "Vc",                    # kinematics
    "R", "cv", "g", "gm1", "cp", "gR", "k_psi", "inv_g", "pr_crit", "psi_crit",  # gas and orifice flow
    "hoh_C", "stroke_pi", "hoh_v0", "A0", "A1", "Tw", "ht_on",                   # wall heat (Hohenberg)
    "cdA_bb", "p_cc", "sq_bb", "gRT_bb", "bb_on",                                # ring pack (blow-by)
    "ivo", "i_dur", "i_k", "evo", "e_dur", "e_k", "closed_lo", "closed_hi",      # valve timing
    "i_cl", "i_port", "e_cl", "e_port",                                          # valve areas
    "p_man", "T_man", "sq_man", "gRT_man", "cpT_man", "p_exh", "pV_port", "tau_port",   # reservoirs
    "soc", "burn", "wiebe_a", "wiebe_m1", "wiebe_norm",                          # combustion (Wiebe)
    "m2_rec", "ert",                                                             # torque
    "fr_fine_max", "fr_fine_dw", "fr_coarse_max", "fr_coarse_dw", "fr_coarse_0"],   # friction tables
    tail="friction_tables")
K = KC.index
_KC_NAMES = KC.names
_N_KC = KC.size

#: the slots of the state table's row ``out`` (the last evaluation's torques [N·m]) and of ``der``
OUT = Layout("torque_out", ["T_P", "T_I", "T_F", "T_ERT"])
DER = Layout("torque_der", ["dT_dtheta", "dT_domega", "substeps"])
