"""Figures of the commands' results (matplotlib, imported on demand, no pyplot state).

  common      what the plot modules share (figures, files, the nominal grid value)
  sweep       a sweep's results table (`jaxmpc report`)
  tuning      the loss curves of `jaxmpc tune`
  stability   the spectral-radius maps of `jaxmpc stability`
  preview     the reference-preview study (linear extrapolation vs true preview)
  reproduce   the seed paper's Figs. 2, 4, 5 and 6 (`jaxmpc reproduce`)
"""
