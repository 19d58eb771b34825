"""The fit layer: observations to parameters, above the scene and the models and below I/O and
the CLI. Turning images into model data (`_observe`), solving (`_fit`, `_texture`, with the
core's `_solve`), the report (`_report`, `_identify`, `_result`), robust weights, devices and
processes (`_shard`, `_distributed`), and what builds on a fit (`_check`, `_select`,
`_evaluate`, `_information`). The public names are re-exported by `phongfit`."""
