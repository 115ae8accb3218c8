//! Novel views: the per-view pipeline of one set of reference views ([`ViewRenderer`]: transfer,
//! classification, intralayer fill) and of a whole environment ([`EnvironmentRenderer`]: the
//! cached composite or the direct method, then the interlayer fill).

mod environment;
mod single;

pub use environment::{EnvironmentRenderer, InterlayerFill, RenderMethod, ViewSettings, ViewStats};
pub(crate) use single::validate_virtual;
pub use single::{MapSource, RenderSettings, RenderStats, RenderedView, StageTimes, ViewRenderer};
