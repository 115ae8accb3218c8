//! Novel views of a whole environment ([`EnvironmentRenderer`]: the cached composite or the
//! direct method, then the interlayer fill). The pipeline of one set of reference views it runs
//! ([`ViewRenderer`]: transfer, classification, intralayer fill) lives upstream in
//! the crate-internal `single_view` module, since the composite draws depth layers with it too;
//! its public types are re-exported here.

mod environment;

pub(crate) use crate::single_view::validate_virtual;
pub use crate::single_view::{
    MapSource, RenderSettings, RenderStats, RenderedView, StageTimes, ViewRenderer,
};
pub use environment::{EnvironmentRenderer, InterlayerFill, RenderMethod, ViewSettings, ViewStats};
