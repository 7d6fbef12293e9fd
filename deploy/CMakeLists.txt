# `brickray cluster up | down`: the local multi-process launcher (deploy/local). The Slurm and
# Kubernetes launchers (deploy/slurm, deploy/kubernetes) are scripts and manifests.
add_library(brickray_launcher local/cluster_command.cpp)
target_link_libraries(brickray_launcher PUBLIC brickray_common CLI11::CLI11 PRIVATE brickray_master_rpc brickray_proto
  nlohmann_json::nlohmann_json)
