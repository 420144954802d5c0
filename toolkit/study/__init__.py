"""Studies: a folder of many recordings (study.toml + raw/), run on Dask, catalogued and reported (docs/study.md)."""
