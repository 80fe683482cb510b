//! What the monitor does with each sample it receives, in one place: check it into the
//! [`Recording`], write it to the run's files ([`Recorder`]), and tell the [`Lifecycle`] what it
//! meant. The process shell only drains its subscribers into [`Intake`], with the receive time.

use crate::ingest::{Ingest, Lifecycle, Recording};
use crate::record::{
    Recorder, RecorderError, Stream, Val, event_fields, heartbeat_fields, state_fields, stats_fields, torque_fields,
};
use std::path::PathBuf;
use twip_shared_types::TimeNs;
use twip_shared_types::payload::{Heartbeat, Phase, RigEvent, StateSample, TimingStats, TorqueSample};

/// The monitor's receiving side of one run.
pub struct Intake {
    /// `Some` until [`Self::finish`].
    recorder: Option<Recorder>,
    /// Everything received, checked.
    pub rec: Recording,
    /// When the run is over.
    pub life: Lifecycle,
    /// The monitor's phase: `Ready` until the first state sample of the motion, then `Running`.
    pub phase: Phase,
    /// The first recording error; samples are no longer written after it.
    error: Option<RecorderError>,
}

impl Intake {
    /// Receives into `recorder`, deciding the end by `life`.
    pub fn new(recorder: Recorder, life: Lifecycle) -> Self {
        Self {
            recorder: Some(recorder),
            rec: Recording::default(),
            life,
            phase: Phase::Ready,
            error: None,
        }
    }

    /// A state sample received at `now`; returns what it meant.
    pub fn state(&mut self, s: &StateSample, now: TimeNs) -> Ingest {
        let ingest = self.rec.on_state(s);
        if ingest.accepted && s.motion_start_ns != 0 && self.phase == Phase::Ready {
            self.phase = Phase::Running;
        }
        self.note(ingest, now);
        self.write(
            Stream::State,
            s.seq,
            now,
            s.sent_ns,
            &state_fields(s, now, ingest.accepted),
        );
        ingest
    }

    /// A torque command received at `now`; returns what it meant.
    pub fn torque(&mut self, t: &TorqueSample, now: TimeNs) -> Ingest {
        let ingest = self.rec.on_torque(t);
        let fields = torque_fields(t, now, self.rec.motion_start_ns, ingest.accepted);
        self.note(ingest, now);
        self.write(Stream::Torque, t.seq, now, t.sent_ns, &fields);
        ingest
    }

    /// A plant event received at `now`; returns what it meant.
    pub fn event(&mut self, e: &RigEvent, now: TimeNs) -> Ingest {
        let ingest = self.rec.on_event(e);
        let fields = event_fields(e, now, self.rec.motion_start_ns, ingest.accepted);
        self.note(ingest, now);
        self.write(Stream::Events, e.seq, now, e.t_ns, &fields);
        ingest
    }

    /// A timing report received at `now`.
    pub fn stats(&mut self, st: &TimingStats, now: TimeNs) {
        let ingest = self.rec.on_stats(st);
        let fields = stats_fields(st, now, self.rec.motion_start_ns, ingest.accepted);
        self.note(ingest, now);
        self.write(Stream::Stats, st.seq, now, st.sent_ns, &fields);
    }

    /// A heartbeat received at `now`.
    pub fn heartbeat(&mut self, h: &Heartbeat, now: TimeNs) {
        let ingest = self.rec.on_heartbeat(h);
        self.note(ingest, now);
        self.write(
            Stream::Heartbeat,
            h.seq,
            now,
            h.sent_ns,
            &heartbeat_fields(h, now, ingest.accepted),
        );
    }

    /// A live parameter change received at `now` (recorded whether or not its texts decode, as
    /// every stream's rejected samples are).
    pub fn param_change(&mut self, c: &twip_shared_types::operate::ParamChange, now: TimeNs) {
        self.rec.on_param_change(c);
        if self.error.is_some() {
            return;
        }
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.write_param_change(c, now, self.rec.motion_start_ns)
        {
            self.error = Some(e);
        }
    }

    /// The channels recorded (none after [`Self::finish`]).
    pub fn channels(&self) -> Vec<crate::record::ChannelInfo> {
        self.recorder.as_ref().map_or_else(Vec::new, Recorder::channels)
    }

    /// Hands every recorded message to `sink` as well (see [`Recorder::set_live`]).
    pub fn set_live(&mut self, sink: crate::record::LiveSink) {
        if let Some(r) = self.recorder.as_mut() {
            r.set_live(sink);
        }
    }

    /// The first recording error since the last call, if any.
    pub fn take_error(&mut self) -> Option<RecorderError> {
        self.error.take()
    }

    /// Flushes the files.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        match self.recorder.as_mut() {
            Some(r) => r.flush(),
            None => Ok(()),
        }
    }

    /// Closes the files (CSV flushed, MCAP finished); returns their paths. Later samples are only
    /// checked, no longer written.
    pub fn finish(&mut self) -> Result<Vec<PathBuf>, RecorderError> {
        match self.recorder.take() {
            Some(r) => r.finish(),
            None => Ok(Vec::new()),
        }
    }

    /// Feeds what a sample meant to the run's lifecycle.
    fn note(&mut self, ingest: Ingest, now: TimeNs) {
        if ingest.from_plant {
            self.life.plant_heard(now);
        }
        if let Some(outcome) = ingest.ends_run {
            self.life.run_ended(now, outcome);
        }
        if let Some(role) = ingest.final_of {
            self.life.final_report(role);
        }
    }

    fn write(&mut self, stream: Stream, seq: u64, recv_ns: TimeNs, publish_ns: TimeNs, fields: &[(&'static str, Val)]) {
        if self.error.is_some() {
            return;
        }
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.write(stream, seq, recv_ns, publish_ns, fields)
        {
            self.error = Some(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{MS, START, state, torque};
    use crate::ingest::{MonitorOutcome, Verdict};
    use twip_shared_types::payload::STATE_FINISHED;

    #[test]
    fn samples_are_checked_recorded_and_end_the_run() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let recorder = match Recorder::create(dir.path()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        let mut intake = Intake::new(recorder, Lifecycle::new(START, 10 * MS));
        let mut ready = state(0, 0, [0.0; 4], 0.0, 0);
        ready.motion_start_ns = 0;
        intake.state(&ready, START);
        assert_eq!(intake.phase, Phase::Ready);
        intake.state(&state(1, MS, [0.0; 4], 0.0, 0), START + MS);
        assert_eq!(intake.phase, Phase::Running);
        intake.torque(&torque(0, 1, MS, 1.0), START + 2 * MS);
        intake.state(&state(2, 2 * MS, [f64::NAN; 4], 0.0, 0), START + 3 * MS);
        intake.state(&state(3, 3 * MS, [0.0; 4], 0.0, STATE_FINISHED), START + 4 * MS);
        // The plant said it is over: done once FINAL_STATS_WAIT_NS passed without the finals.
        let later = START + 4 * MS + crate::ingest::FINAL_STATS_WAIT_NS;
        assert_eq!(
            intake.life.check(later, false),
            Verdict::Done(MonitorOutcome::Completed)
        );
        assert_eq!((intake.rec.states.len(), intake.rec.state_counts.rejected), (3, 1));
        assert!(intake.take_error().is_none());
        let files = match intake.finish() {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(files.len(), 5);
        let (_, rows) = match crate::read_csv(&dir.path().join("state.csv")) {
            Ok(x) => x,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(rows.len(), 4, "every sample is recorded, the rejected one too");
        // After finish, samples are still checked but no longer written.
        intake.torque(&torque(1, 3, 3 * MS, 1.0), later);
        assert_eq!(intake.rec.torques.len(), 2);
    }
}
