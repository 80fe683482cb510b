//! The two ends of a session, which every transport implements: ping's sends and waits for the
//! echo, pong's echoes.

use super::peer::Watch;
use super::wire::Times;

/// Ping's end of a session.
pub(super) trait PingSide {
    /// Sends exchange `seq` and waits for its echo.
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times>;
    /// Sends the stop message.
    fn stop(&mut self) -> anyhow::Result<()>;
}

/// Pong's end of a session.
pub(super) trait PongSide {
    /// Waits for one message and echoes it; false for the stop message.
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool>;
}
