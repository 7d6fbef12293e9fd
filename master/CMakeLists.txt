# brickray_master: sessions, the frame scheduler and the compositor, without gRPC.
add_library(brickray_master session.cpp session_core.cpp frame_scheduler.cpp master_core.cpp)
target_link_libraries(brickray_master PUBLIC brickray_common nlohmann_json::nlohmann_json)  # session.h names nlohmann::json

# brickray_master_rpc: the Master and Tiles services and the client's handle (the one place
# that converts the master's messages).
# The browser viewer's files (master/web/), compiled into the master (web_gateway.h).
set(BRICKRAY_WEB_FILES index.html viewer.js viewer.css)
set(web_assets_cpp ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp)
set(web_deps "")
foreach(f ${BRICKRAY_WEB_FILES})
  list(APPEND web_deps ${CMAKE_CURRENT_SOURCE_DIR}/web/${f})
endforeach()
string(REPLACE ";" "\\;" web_files_arg "${BRICKRAY_WEB_FILES}")
add_custom_command(OUTPUT ${web_assets_cpp}
  COMMAND ${CMAKE_COMMAND} -DOUT=${web_assets_cpp} -DNAMESPACE=brickray::master
          -DBASE=${CMAKE_CURRENT_SOURCE_DIR}/web "-DFILES=${web_files_arg}" -P ${PROJECT_SOURCE_DIR}/cmake/embed_files.cmake
  DEPENDS ${web_deps} ${PROJECT_SOURCE_DIR}/cmake/embed_files.cmake
  COMMENT "embedding the viewer (master/web)")

add_library(brickray_master_rpc master_service.cpp master_client.cpp web_gateway.cpp ${web_assets_cpp})
target_link_libraries(brickray_master_rpc PUBLIC brickray_master PRIVATE brickray_proto brickray_dataserver_rpc)

add_executable(brickray-master master_main.cpp)
target_link_libraries(brickray-master PRIVATE brickray_master_rpc CLI11::CLI11)

# `brickray client | status` (master/cli): a client of a running master.
add_library(brickray_client_cli cli/client_command.cpp)
target_link_libraries(brickray_client_cli PUBLIC brickray_common CLI11::CLI11 PRIVATE brickray_master_rpc brickray_proto
  nlohmann_json::nlohmann_json)
