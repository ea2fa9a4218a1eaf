//! Post-processing (OpenPCDet's `model_utils` and the head's `generate_predicted_boxes`): the box coder shared by
//! targets, loss and decoding, the one decoder of raw outputs, rotated NMS and box voting.

pub mod coder;
pub mod decode;
pub mod nms;
pub mod vote;
