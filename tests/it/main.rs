//! Integration tests: a real server on loopback, every transport.

mod bad_input;
mod batching;
mod cli;
mod common;
mod health;
mod options;
mod overload;
mod transports;
