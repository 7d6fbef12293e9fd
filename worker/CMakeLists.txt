add_subdirectory(render)
add_subdirectory(study)

# brickray_worker_node: what a worker process adds to the render core: the BrickSource over
# the node's DataServer (shared memory + its gRPC client).
add_library(brickray_worker_node node/dataserver_brick_source.cpp)
target_link_libraries(brickray_worker_node PUBLIC brickray_render brickray_dataserver_rpc)

# brickray_worker_tiles: the worker's link to the master (Tiles stream), and brickray-worker.
add_library(brickray_worker_tiles tile_worker.cpp)
target_link_libraries(brickray_worker_tiles PUBLIC brickray_render PRIVATE brickray_proto TBB::tbb)
add_executable(brickray-worker worker_main.cpp)
target_link_libraries(brickray-worker PRIVATE brickray_worker_tiles brickray_worker_node brickray_proto CLI11::CLI11)

# `brickray render | tf | compare | study | extract` (the render core from the command line), and the `brickray`
# executable: its main only dispatches to each module's commands (worker/cli/brickray_main.cpp).
add_library(brickray_render_cli cli/render_commands.cpp cli/study_command.cpp cli/extract_command.cpp)
target_link_libraries(brickray_render_cli PUBLIC brickray_common CLI11::CLI11 PRIVATE brickray_worker_node
  brickray_render brickray_study TBB::tbb nlohmann_json::nlohmann_json)
add_executable(brickray cli/brickray_main.cpp)
target_link_libraries(brickray PRIVATE brickray_render_cli brickray_store_cli brickray_client_cli brickray_launcher
  brickray_common CLI11::CLI11)
