//! egoradar optimiser: loop detection and the SE(2) pose graph with g2o import and export
