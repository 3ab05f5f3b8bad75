/* brdfd-drop SCENE_ID: DropScene through libbrdfclient (brdfctl has no drop
 * command). Used by tests/systemd to send every request type through the
 * socket-activated daemon under its sandbox. Exit 0 dropped, 1 not found or
 * refused, 3 unreachable. */
#include <stdio.h>

#include "brdfclient.h"

int main(int argc, char **argv)
{
        struct brdfc_conn *c;
        struct brdfc_error err;
        int dropped = 0;

        if (argc != 2) {
                fprintf(stderr, "usage: brdfd-drop SCENE_ID\n");
                return 2;
        }
        if (brdfc_connect(NULL, "brdfd-drop", &c, &err) < 0) {
                fprintf(stderr, "brdfd-drop: %s\n", err.msg);
                return 3;
        }
        if (brdfc_drop_scene(c, argv[1], &dropped) < 0) {
                fprintf(stderr, "brdfd-drop: %s\n", brdfc_last_error(c)->msg);
                brdfc_close(c);
                return 1;
        }
        brdfc_close(c);
        printf("%s\n", dropped ? "dropped" : "not found");
        return dropped ? 0 : 1;
}
