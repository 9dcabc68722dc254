"""ASFO: Action-Semantic Frequency-aware Oversampling (paper, Sec. "Motion Generation", eqs. for ρ_m, r_j, p_mir)."""
