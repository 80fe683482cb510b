//! The keys `identify` can fit: the `[plant.params]` keys, the motor torque bias and the input
//! delay, each with its launch.toml name and its unit in the fit.

use std::fmt;
use std::str::FromStr;
use twip_shared_types::ModelParams;

/// A quantity the fit can estimate, named as launch.toml names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ParamKey {
    /// `plant.input_delay_s`: τ.
    InputDelay,
    /// `plant.disturbance.torque_bias_nm`: a constant offset of the motor torque.
    TorqueBias,
    /// `plant.params.com_height_m`: l.
    ComHeight,
    /// `plant.params.body_inertia_kg_m2`: I_B.
    BodyInertia,
    /// `plant.params.wheel_inertia_kg_m2`: I_w.
    WheelInertia,
    /// `plant.params.body_mass_kg`: M.
    BodyMass,
    /// `plant.params.wheel_mass_kg`: M_w.
    WheelMass,
    /// `plant.params.wheel_radius_m`: r (normally fixed: the encoders measure x through it).
    WheelRadius,
    /// `plant.params.gravity_m_s2`: g (normally fixed).
    Gravity,
}

/// The default set, in the order of preference the identifiability test accepts them: τ and the
/// bias, then the keys a user usually cannot measure (l, I_B, I_w) before those a scale gives.
pub const DEFAULT_KEYS: [ParamKey; 7] = [
    ParamKey::InputDelay,
    ParamKey::TorqueBias,
    ParamKey::ComHeight,
    ParamKey::BodyInertia,
    ParamKey::WheelInertia,
    ParamKey::BodyMass,
    ParamKey::WheelMass,
];

/// Every key, for parsing and messages.
pub const ALL_KEYS: [ParamKey; 9] = [
    ParamKey::InputDelay,
    ParamKey::TorqueBias,
    ParamKey::ComHeight,
    ParamKey::BodyInertia,
    ParamKey::WheelInertia,
    ParamKey::BodyMass,
    ParamKey::WheelMass,
    ParamKey::WheelRadius,
    ParamKey::Gravity,
];

/// The plant quantities one trial of the fit simulates with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantValues {
    /// The `[plant.params]`.
    pub params: ModelParams,
    /// `plant.disturbance.torque_bias_nm`, N·m.
    pub torque_bias_nm: f64,
    /// `plant.input_delay_s`, s.
    pub input_delay_s: f64,
}

impl ParamKey {
    /// The dotted launch.toml key (`plant.params.body_mass_kg`).
    pub fn key(self) -> &'static str {
        match self {
            Self::InputDelay => "plant.input_delay_s",
            Self::TorqueBias => "plant.disturbance.torque_bias_nm",
            Self::ComHeight => "plant.params.com_height_m",
            Self::BodyInertia => "plant.params.body_inertia_kg_m2",
            Self::WheelInertia => "plant.params.wheel_inertia_kg_m2",
            Self::BodyMass => "plant.params.body_mass_kg",
            Self::WheelMass => "plant.params.wheel_mass_kg",
            Self::WheelRadius => "plant.params.wheel_radius_m",
            Self::Gravity => "plant.params.gravity_m_s2",
        }
    }

    /// The last part of [`Self::key`] (`body_mass_kg`).
    pub fn name(self) -> &'static str {
        let key = self.key();
        key.rsplit('.').next().unwrap_or(key)
    }

    /// The unit of the value, for reports.
    pub fn unit(self) -> &'static str {
        match self {
            Self::InputDelay => "s",
            Self::TorqueBias => "N·m",
            Self::ComHeight | Self::WheelRadius => "m",
            Self::BodyInertia | Self::WheelInertia => "kg m²",
            Self::BodyMass | Self::WheelMass => "kg",
            Self::Gravity => "m/s²",
        }
    }

    /// True for the `[plant.params]` keys (fitted relative to the run's value).
    pub fn is_model_param(self) -> bool {
        !matches!(self, Self::InputDelay | Self::TorqueBias)
    }

    /// The key's value in `values`.
    pub fn get(self, values: &PlantValues) -> f64 {
        let p = &values.params;
        match self {
            Self::InputDelay => values.input_delay_s,
            Self::TorqueBias => values.torque_bias_nm,
            Self::ComHeight => p.com_height_m,
            Self::BodyInertia => p.body_inertia_kg_m2,
            Self::WheelInertia => p.wheel_inertia_kg_m2,
            Self::BodyMass => p.body_mass_kg,
            Self::WheelMass => p.wheel_mass_kg,
            Self::WheelRadius => p.wheel_radius_m,
            Self::Gravity => p.gravity_m_s2,
        }
    }

    /// Sets the key's value in `values`.
    pub fn set(self, values: &mut PlantValues, value: f64) {
        let p = &mut values.params;
        match self {
            Self::InputDelay => values.input_delay_s = value,
            Self::TorqueBias => values.torque_bias_nm = value,
            Self::ComHeight => p.com_height_m = value,
            Self::BodyInertia => p.body_inertia_kg_m2 = value,
            Self::WheelInertia => p.wheel_inertia_kg_m2 = value,
            Self::BodyMass => p.body_mass_kg = value,
            Self::WheelMass => p.wheel_mass_kg = value,
            Self::WheelRadius => p.wheel_radius_m = value,
            Self::Gravity => p.gravity_m_s2 = value,
        }
    }

    /// The fit's coordinate of the key: the `[plant.params]` keys relative to the run's value
    /// (1 = unchanged), the bias in N·m, τ in ms; all of order one.
    pub(crate) fn theta_of(self, value: f64, run: &PlantValues) -> f64 {
        match self {
            Self::InputDelay => value * 1e3,
            Self::TorqueBias => value,
            _ => value / self.get(run),
        }
    }

    /// The inverse of [`Self::theta_of`].
    pub(crate) fn value_of_theta(self, theta: f64, run: &PlantValues) -> f64 {
        match self {
            Self::InputDelay => theta * 1e-3,
            Self::TorqueBias => theta,
            _ => theta * self.get(run),
        }
    }

    /// The finite-difference step of the fit's coordinate.
    pub(crate) fn theta_step(self) -> f64 {
        match self {
            Self::InputDelay => 0.01, // 10 µs
            Self::TorqueBias => 1e-5,
            _ => 1e-6,
        }
    }
}

impl fmt::Display for ParamKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key())
    }
}

/// A key `identify` does not know.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown key {given:?} to identify; known: {known}")]
pub struct UnknownKey {
    /// What was given.
    pub given: String,
    /// The known keys, comma-separated.
    pub known: String,
}

impl FromStr for ParamKey {
    type Err = UnknownKey;

    /// The dotted key (`plant.params.body_mass_kg`) or its last part (`body_mass_kg`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ALL_KEYS
            .into_iter()
            .find(|k| k.key() == s || k.name() == s)
            .ok_or_else(|| UnknownKey {
                given: s.to_owned(),
                known: ALL_KEYS.map(ParamKey::name).join(", "),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_parse_by_either_name_and_round_trip_their_coordinates() {
        for key in ALL_KEYS {
            assert_eq!(key.key().parse::<ParamKey>(), Ok(key));
            assert_eq!(key.name().parse::<ParamKey>(), Ok(key));
        }
        let err = "mass".parse::<ParamKey>().unwrap_err();
        assert!(err.to_string().contains("body_mass_kg"), "{err}");
        let run = PlantValues {
            params: ModelParams::paper(),
            torque_bias_nm: 0.0,
            input_delay_s: 0.01,
        };
        for key in ALL_KEYS {
            let v = key.get(&run) * 1.3 + 0.01;
            assert!((key.value_of_theta(key.theta_of(v, &run), &run) - v).abs() < 1e-12);
        }
        assert_eq!(ParamKey::ComHeight.theta_of(1.2, &run), 1.2);
    }
}
