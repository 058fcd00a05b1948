"""egonorm_eval: the offline evaluation (METHOD.md's runs, metrics tables and figures).

:mod:`.clips` picks the clips, :mod:`.overrides` reads method-setting overrides,
:mod:`.evaluate` runs every clip x avatar x method and writes the report,
:mod:`.report_plots` draws its figures (matplotlib, imported only when drawing).
"""
