"""The episode format: schema, protobuf messages, MCAP writer and reader, recording at 5 Hz, the paper's filtering, stats and replay."""
