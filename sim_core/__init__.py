"""sim_core: the double-cone DEA model of the paper, its solvers and studies. numpy/scipy/numba only."""

__all__ = ["params", "model", "scene", "integrators", "kernels", "simulator", "waveforms", "health"]
