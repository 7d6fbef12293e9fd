# brickray_proto: the one generated library (protobuf messages and gRPC stubs) for every
# .proto file in this folder. Only the RPC adapters link it; the render core never does.
file(GLOB BRICKRAY_PROTO_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.proto)
set(gen_dir ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${gen_dir})
set(gen_srcs)
foreach(proto ${BRICKRAY_PROTO_FILES})
  get_filename_component(stem ${proto} NAME_WE)
  set(outs ${gen_dir}/${stem}.pb.cc ${gen_dir}/${stem}.pb.h ${gen_dir}/${stem}.grpc.pb.cc ${gen_dir}/${stem}.grpc.pb.h)
  add_custom_command(OUTPUT ${outs}
    COMMAND protobuf::protoc ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --cpp_out=${gen_dir} --grpc_out=${gen_dir}
      --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin> ${proto}
    DEPENDS ${proto} protobuf::protoc gRPC::grpc_cpp_plugin
    COMMENT "protoc ${stem}.proto")
  list(APPEND gen_srcs ${outs})
endforeach()
add_library(brickray_proto ${gen_srcs} grpc_util.cpp http_server.cpp)
target_include_directories(brickray_proto SYSTEM PUBLIC ${gen_dir})
set_source_files_properties(${gen_srcs} PROPERTIES COMPILE_OPTIONS -w)
target_include_directories(brickray_proto PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(brickray_proto PUBLIC brickray_common protobuf::libprotobuf gRPC::grpc++ gRPC::grpc++_reflection)
