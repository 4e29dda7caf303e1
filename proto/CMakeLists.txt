# rpgpe.v1 protocol: generated protobuf/gRPC code (in the build tree) and the
# one place where protobuf messages convert to and from domain types.
set(RPGPE_PROTO ${CMAKE_CURRENT_SOURCE_DIR}/rpgpe/v1/rpgpe.proto)
set(RPGPE_GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen)
set(RPGPE_GEN_SRCS
  ${RPGPE_GEN_DIR}/rpgpe/v1/rpgpe.pb.cc
  ${RPGPE_GEN_DIR}/rpgpe/v1/rpgpe.grpc.pb.cc)
set(RPGPE_GEN_HDRS
  ${RPGPE_GEN_DIR}/rpgpe/v1/rpgpe.pb.h
  ${RPGPE_GEN_DIR}/rpgpe/v1/rpgpe.grpc.pb.h)
file(MAKE_DIRECTORY ${RPGPE_GEN_DIR})
add_custom_command(
  OUTPUT ${RPGPE_GEN_SRCS} ${RPGPE_GEN_HDRS}
  COMMAND protobuf::protoc
  ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
       --cpp_out=${RPGPE_GEN_DIR}
       --grpc_out=${RPGPE_GEN_DIR}
       --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN}
       ${RPGPE_PROTO}
  DEPENDS ${RPGPE_PROTO}
  COMMENT "Generating rpgpe.v1 protobuf and gRPC code")

add_library(rpgpe_proto ${RPGPE_GEN_SRCS})
# Generated code is not ours: no warnings from it.
set_source_files_properties(${RPGPE_GEN_SRCS} PROPERTIES COMPILE_OPTIONS "-w")
target_include_directories(rpgpe_proto SYSTEM PUBLIC ${RPGPE_GEN_DIR})
target_link_libraries(rpgpe_proto PUBLIC protobuf::libprotobuf PkgConfig::GRPCPP)

add_library(rpgpe_convert convert.cc convert_workers.cc grpc_status.cc policy_file.cc)
target_link_libraries(rpgpe_convert PUBLIC rpgpe_proto rpgpe_service rpgpe_common)
rpgpe_unity(rpgpe_convert)
