"""Stage names of a frame and the device time of the stages that have no device model.

Frame records list each stage on both clocks. Per-follower stages are named
`<stage>/follower-<id>`; the summary pools them by the part before the slash.
"""

#: Device time of a capture: the camera's, not the onboard computer's; the paper's latencies
#: leave it out, and rendering the synthetic world here is no onboard work either.
CAPTURE_DEVICE_MS = 0.0
#: Device time of turning logits into labels + probabilities at the output size: part of the
#: calibrated inference latency (the paper's TX2 figures are those of producing the segmentation).
INCLUDED_IN_INFERENCE_MS = 0.0

LEADER_CAPTURE = "leader_capture"
LEADER_INFERENCE = "leader_inference"
UPSAMPLE = "upsample"
SELECTION = "selection"
REQUEST_SEND = "request_send"
REQUEST_TRANSIT = "request_transit"
FOLLOWER_CAPTURE = "follower_capture"
FOLLOWER_INFERENCE = "follower_inference"
FOLLOWER_POSTPROCESS = "follower_postprocess"
RESULT_TRANSIT = "result_transit"
RESULT_WAIT = "result_wait"
FUSION = "fusion"
E2E = "e2e"
#: Under --pipeline only: how long the frame, segmented, waited for the leader to finish the
#: previous frame (collect and fuse it) before its cells were selected.
PREVIOUS_FRAME = "previous_frame"

#: The leader's own stages, in frame order (the e2e time is theirs plus the leader's bookkeeping,
#: plus `PREVIOUS_FRAME` under --pipeline).
LEADER_STAGES = (LEADER_CAPTURE, LEADER_INFERENCE, UPSAMPLE, SELECTION, REQUEST_SEND, RESULT_WAIT, FUSION)
#: The leader's stages of step 1 (capture and forward pass), which --pipeline overlaps with the
#: previous frame's finish.
CAPTURE_STAGES = (LEADER_CAPTURE, LEADER_INFERENCE, UPSAMPLE)
#: Stages a follower reports in its result's timings, in order.
FOLLOWER_STAGES = (REQUEST_TRANSIT, FOLLOWER_CAPTURE, FOLLOWER_INFERENCE, FOLLOWER_POSTPROCESS)
#: A follower's whole path through the frame as the leader records it: its stages, then the
#: result's transit.
FOLLOWER_PATH = (*FOLLOWER_STAGES, RESULT_TRANSIT)
