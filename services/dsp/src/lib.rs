//! egoradar DSP: range and Doppler FFT, TDM-MIMO, FFT and Capon beamforming, CFAR, peaks, descriptors
