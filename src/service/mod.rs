//! Transport-neutral service core plus gRPC, HTTP and zenoh adapters (to be written).
