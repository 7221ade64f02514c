"""The paper's experiments (docs/semantics.md §7): scaling against the expert (Fig. 5), reward and
state clustering (Fig. 3), the discharging scenario (Figs. 6-7) and the one-command reproduction
report. Each ``*_command`` runs an experiment and writes JSON; each ``plot_*`` redraws its figures
from that JSON alone."""
