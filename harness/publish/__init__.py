"""The publish stage: reports (Markdown, HTML, charts, image grids, the paper's tables) made from
stored results only; it never imports the run stage.
"""
