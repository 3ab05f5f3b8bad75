# proto: the wire schema (brdfd.proto, compiled by protoc-c at build time, so
# the .proto stays the single source usable by any language) and the framing
# library shared by the daemon and the clients.
proto_gen = custom_target('brdfd-pb-c',
  input : 'brdfd.proto',
  output : ['brdfd.pb-c.c', 'brdfd.pb-c.h'],
  command : [protoc_c, '--proto_path=@CURRENT_SOURCE_DIR@',
             '--c_out=@OUTDIR@', '@INPUT@'])

proto_lib = static_library('brdfproto',
  [proto_gen, files('frame.c')],
  dependencies : [protobufc_dep],
  # protoc-c output is not -Wextra -Wpedantic clean on every version.
  c_args : cc.get_supported_arguments(['-Wno-missing-field-initializers']))

proto_dep = declare_dependency(link_with : proto_lib,
  sources : [proto_gen[1]],
  include_directories : include_directories('.'),
  dependencies : [protobufc_dep])

# The fixed limits and pure validation rules shared by the render core and
# brdfctl (validate.h): libm only, so the client checks a scene before
# upload with the daemon's own rules. (Not limits.h: proto/ is on the
# include path and would shadow <limits.h>.)
validate_lib = static_library('brdfvalidate', files('validate.c'),
  dependencies : [m_dep])
validate_dep = declare_dependency(link_with : validate_lib,
  include_directories : include_directories('.'),
  dependencies : [m_dep])
