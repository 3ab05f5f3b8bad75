/* brdfctl built without VTK (-Dvolumes=disabled, or libvtk9-dev missing
 * with auto): a scene that references a volume gets an error saying so. */
#include <errno.h>

#include "volume.h"

bool volume_supported(void)
{
        return false;
}

void volume_set_progress(bool on)
{
        (void)on;
}

int volume_extract(const struct volume_request *q, struct volume_result *ret, struct core_error *err)
{
        (void)ret;
        return core_error_set(err, -ENOTSUP,
                              "%s: this brdfctl was built without volume support (meson -Dvolumes=enabled, Debian package libvtk9-dev)",
                              q->path);
}

void volume_result_free(struct volume_result *r)
{
        (void)r;
}
