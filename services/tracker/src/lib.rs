//! egoradar tracker: constant-velocity Kalman multi-target tracking with gating, association and track management
