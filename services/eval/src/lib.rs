//! egoradar evaluation: ATE, RPE, yaw and drift metrics with evo's definitions, and plots
