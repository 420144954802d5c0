"""The archive's wire format: protobuf block messages (schemas ``gyrofree.v1``), their compiled encoders and
decoders (:mod:`.blocks_v1`), Foxglove ``FrameTransform`` previews (:mod:`.transforms`), the embedded
FileDescriptorSets (:mod:`.schemas`) and the generated classes (:mod:`.pb`).  Knows nothing about MCAP
records: encoders return message payloads, which the container frames."""
