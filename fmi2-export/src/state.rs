//! The FMI 2.0 Co-Simulation call state machine, as data: a state is one bit, each
//! function has the mask of states it may be called in (FMI 2.0 section 4.2.4, the
//! same table the Modelica Reference-FMUs use).

/// Where an instance is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[repr(u16)]
pub enum State {
    Instantiated = 1 << 1,
    InitializationMode = 1 << 2,
    StepComplete = 1 << 3,
    StepInProgress = 1 << 4,
    StepFailed = 1 << 5,
    StepCanceled = 1 << 6,
    Terminated = 1 << 7,
    Error = 1 << 8,
    Fatal = 1 << 9,
}

impl State {
    pub const fn bit(self) -> u16 {
        self as u16
    }

    pub const fn name(self) -> &'static str {
        match self {
            State::Instantiated => "Instantiated",
            State::InitializationMode => "InitializationMode",
            State::StepComplete => "StepComplete",
            State::StepInProgress => "StepInProgress",
            State::StepFailed => "StepFailed",
            State::StepCanceled => "StepCanceled",
            State::Terminated => "Terminated",
            State::Error => "Error",
            State::Fatal => "Fatal",
        }
    }
}

use State::*;

const fn mask(states: &[State]) -> u16 {
    let mut m = 0;
    let mut i = 0;
    while i < states.len() {
        m |= states[i].bit();
        i += 1;
    }
    m
}

/// The FMI functions that take an instance, for the state checks and log lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Call {
    SetDebugLogging,
    FreeInstance,
    SetupExperiment,
    EnterInitializationMode,
    ExitInitializationMode,
    Terminate,
    Reset,
    GetValues,
    SetReal,
    SetOther,
    FmuState,
    GetDirectionalDerivative,
    SetRealInputDerivatives,
    GetRealOutputDerivatives,
    DoStep,
    CancelStep,
    GetStatus,
}

impl Call {
    /// The states in which the call is legal.
    pub const fn allowed(self) -> u16 {
        const ANY_BUT_PROGRESS: u16 = mask(&[
            Instantiated,
            InitializationMode,
            StepComplete,
            StepFailed,
            StepCanceled,
            Terminated,
            Error,
        ]);
        match self {
            Call::SetDebugLogging => mask(&[
                Instantiated,
                InitializationMode,
                StepComplete,
                StepInProgress,
                StepFailed,
                StepCanceled,
                Terminated,
                Error,
            ]),
            Call::FreeInstance | Call::Reset | Call::FmuState => ANY_BUT_PROGRESS,
            Call::SetupExperiment | Call::EnterInitializationMode => Instantiated.bit(),
            Call::ExitInitializationMode => InitializationMode.bit(),
            Call::Terminate => mask(&[StepComplete, StepFailed]),
            Call::GetValues | Call::GetDirectionalDerivative => mask(&[
                InitializationMode,
                StepComplete,
                StepFailed,
                StepCanceled,
                Terminated,
                Error,
            ]),
            Call::SetReal | Call::SetOther | Call::SetRealInputDerivatives => {
                mask(&[Instantiated, InitializationMode, StepComplete])
            }
            Call::GetRealOutputDerivatives => {
                mask(&[StepComplete, StepFailed, StepCanceled, Terminated, Error])
            }
            Call::DoStep => StepComplete.bit(),
            Call::CancelStep => StepInProgress.bit(),
            Call::GetStatus => mask(&[StepComplete, StepInProgress, StepFailed, Terminated]),
        }
    }

    pub fn is_allowed_in(self, s: State) -> bool {
        self.allowed() & s.bit() != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_follow_the_standard() {
        assert!(Call::DoStep.is_allowed_in(StepComplete));
        assert!(!Call::DoStep.is_allowed_in(Instantiated));
        assert!(!Call::DoStep.is_allowed_in(InitializationMode));
        assert!(!Call::GetValues.is_allowed_in(Instantiated));
        assert!(Call::SetReal.is_allowed_in(Instantiated));
        assert!(!Call::SetReal.is_allowed_in(Terminated));
        assert!(Call::Reset.is_allowed_in(Error));
        assert!(!Call::Reset.is_allowed_in(Fatal));
        assert!(!Call::FreeInstance.is_allowed_in(StepInProgress));
        assert!(Call::Terminate.is_allowed_in(StepFailed));
        assert!(!Call::EnterInitializationMode.is_allowed_in(StepComplete));
    }
}
