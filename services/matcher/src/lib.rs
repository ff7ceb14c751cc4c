//! egoradar matcher: ICP and ROI-correlation grid-search odometry, SE(2) integration
