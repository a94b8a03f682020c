"""``mavform campaign``: Monte Carlo evidence on Dask (issue 13, docs/campaigns.md).

Pure, no I/O: :mod:`~mavform.campaign.family` (the family file's format and checks),
:mod:`~mavform.campaign.draw` (one random scenario, shared with the seed sweep), :mod:`~mavform.campaign.tomlout`
(a scenario document as TOML), :mod:`~mavform.campaign.task` (one draw: drawn, materialised, flown, turned into
rows), :mod:`~mavform.campaign.rows` (the table's schema), :mod:`~mavform.campaign.stats` and
:mod:`~mavform.campaign.summary` (the report's numbers).

Edges: :mod:`~mavform.campaign.store` (the campaign folder, Parquet parts), :mod:`~mavform.campaign.runner`
(Dask), :mod:`~mavform.campaign.progress` (the progress line), :mod:`~mavform.campaign.report` (report.md and its
figures, matplotlib); the command line is ``mavform/cli/campaign.py``.
"""
