"""What a run's recorded signals say: metrics (``metrics``), run and comparison figures
(``figures``), the paper's Figures 2-7 (``paper_figures``), and controllers side by side with the
suite's verdict (``comparison``)."""
