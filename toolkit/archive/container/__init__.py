"""The MCAP container: writing MCAP files (:mod:`.mcap_writer`), the one walker over the records of a
decompressed chunk (:mod:`.records`), chunk selection and loading (:mod:`.chunks`) and the sequential,
damage-tolerant scan of a whole file (:mod:`.scan`).  Knows nothing about gyrofree's messages."""
