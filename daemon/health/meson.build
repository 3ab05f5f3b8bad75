health_lib = static_library('brdfhealth', files('stats.c'),
  dependencies : [thread_dep])
health_dep = declare_dependency(link_with : health_lib,
  include_directories : include_directories('.'), dependencies : [thread_dep])
