"""The analyse stage: pure agreement metrics (``metrics``) and the regression gate (``gate``).

It reads the store and never imports the run stage: a result is analysed the same whether it
was just run or loaded from a store written elsewhere.
"""
