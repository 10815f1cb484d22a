# DECO with the larger matching budget, for where the time is there (a GPU, a faster
# onboard CPU, a camera below 1 Hz): K = 768 of 3072 candidates and 1536 reference
# keypoints per patch instead of the default's 512 and 1024. On the cross-domain
# reference set (seasonal change, moved cars) it localizes 70 % of the frames within 3 m
# against the default's 52 %; elsewhere the two are within a frame or two. On this
# project's 2-core CPU it is about 110 ms slower per frame and the live node falls behind
# a 1 Hz camera (median latency 1.3 s against 0.9 s): docs/benchmark.md, "The default".
#   deco localize --config config/accurate.yaml ...   |   deco_node config_file:=config/accurate.yaml
mode: deco
covis: {top_k: 768, candidate_multiplier: 4}
reference: {max_keypoints: 1536}
