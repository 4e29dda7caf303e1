# rpgpe-plugin: the C ABI header for rpgpe environment plugins
# (include/rpgpe/env_plugin.h). find_package(rpgpe-plugin CONFIG) gives the
# header-only target rpgpe::plugin.
get_filename_component(_rpgpe_plugin_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)
if(NOT TARGET rpgpe::plugin)
  add_library(rpgpe::plugin INTERFACE IMPORTED)
  set_target_properties(rpgpe::plugin PROPERTIES
                        INTERFACE_INCLUDE_DIRECTORIES "${_rpgpe_plugin_prefix}/include")
endif()
set(rpgpe-plugin_ABI_VERSION 1)
unset(_rpgpe_plugin_prefix)
