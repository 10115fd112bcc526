//! The gRPC codec: tonic's prost codec, except that a message that does not
//! decode is INVALID_ARGUMENT (bad input), not tonic's INTERNAL.

use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

/// Named by build.rs (`codec_path`) for the generated `GraspPlanner` code.
#[derive(Debug, Clone)]
pub struct PlanCodec<T, U>(ProstCodec<T, U>);

impl<T, U> Default for PlanCodec<T, U> {
    fn default() -> Self {
        Self(ProstCodec::default())
    }
}

impl<T, U> Codec for PlanCodec<T, U>
where
    T: prost::Message + Send + 'static,
    U: prost::Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = PlanDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        self.0.encoder()
    }

    fn decoder(&mut self) -> Self::Decoder {
        PlanDecoder(self.0.decoder())
    }
}

#[derive(Debug, Clone)]
pub struct PlanDecoder<U>(ProstDecoder<U>);

impl<U: prost::Message + Default> Decoder for PlanDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.0.decode(buf).map_err(|status| match status.code() {
            tonic::Code::Internal => {
                Status::invalid_argument(format!("malformed protobuf: {}", status.message()))
            }
            _ => status,
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}
