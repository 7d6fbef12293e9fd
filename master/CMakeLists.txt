# brickray_master: sessions, the frame scheduler and the compositor, without gRPC.
add_library(brickray_master session.cpp frame_scheduler.cpp master_core.cpp)
target_link_libraries(brickray_master PUBLIC brickray_common nlohmann_json::nlohmann_json)  # session.h names nlohmann::json

# brickray_master_rpc: the Master and Tiles services and the client's handle (the one place
# that converts the master's messages).
add_library(brickray_master_rpc master_service.cpp master_client.cpp)
target_link_libraries(brickray_master_rpc PUBLIC brickray_master PRIVATE brickray_proto brickray_dataserver_rpc)

add_executable(brickray-master master_main.cpp)
target_link_libraries(brickray-master PRIVATE brickray_master_rpc CLI11::CLI11)
