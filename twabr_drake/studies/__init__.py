"""Studies over many closed-loop runs: robustness (Monte Carlo), region of attraction, executors."""
