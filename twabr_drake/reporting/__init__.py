"""Figures and reports: the run's figure (``plotting``), the tutorials' figures
(``figures``), the ``analyze`` page (``analysis_plots``), the robustness figure,
block diagrams (``render``) and the 3-D animation (``animation``, Meshcat)."""
