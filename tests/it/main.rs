//! Integration tests: a real server on loopback, every transport.

mod bad_input;
mod batching;
mod common;
mod health;
mod options;
mod overload;
mod plan_cli;
mod transports;
