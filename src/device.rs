//! The compute device: Burn's ndarray CPU backend (the default) or its newer flex backend.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

/// Which Burn CPU device a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceKind {
    /// Burn's ndarray CPU backend.
    #[default]
    Ndarray,
    /// Burn's flex CPU backend (faster on the tiny ops of RL updates).
    Flex,
}

impl DeviceKind {
    /// The plain (inference) device.
    pub fn device(self) -> Device {
        match self {
            // Deprecated in Burn 0.22 in favour of flex, but ndarray is the device the
            // users asked for as the default.
            #[allow(deprecated)]
            DeviceKind::Ndarray => Device::ndarray(),
            DeviceKind::Flex => Device::flex(),
        }
    }

    /// The same device with autodiff enabled (for training).
    pub fn autodiff(self) -> Device {
        self.device().autodiff()
    }

    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Ndarray => "ndarray",
            DeviceKind::Flex => "flex",
        }
    }
}
