"""The I/O layer: datasets on disk (`_dataset`), image files (`_imageio`), material export
(`_export`) and figures (`_plot`). It uses the fit layer, never the reverse; importers of
other capture layouts are in `phongfit.importers`. The public names are re-exported by
`phongfit`."""
