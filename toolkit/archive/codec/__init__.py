"""The archive's wire format: protobuf block messages (schemas ``gyrofree.v1``), their compiled encoders and
decoders (:mod:`.blocks_v1`), Foxglove ``FrameTransform`` previews (:mod:`.transforms`), the message classes
and the embedded FileDescriptorSets (:mod:`.schemas`, built from the compiled ``.proto`` files).  Knows
nothing about MCAP records: encoders return message payloads, which the container frames."""
