"""What a run's recorded signals say: metrics (``metrics``), run figures (``figures``) and the
paper's Figures 2-7 (``paper_figures``)."""
