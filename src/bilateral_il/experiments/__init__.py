"""Experiments: the paper's experiment end to end (:mod:`.reproduce`) and its report (:mod:`.report`).

The top library layer: it drives collect, train and run and is itself used only by the
command line (docs/ARCHITECTURE.md).
"""
