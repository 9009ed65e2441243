/*
 * libcosim as a native host: a C program (no Python in the process) that loads libcosim's C
 * library (libcosimc.so, the one libcosimpy ships), runs an OSP system structure and prints
 * the last values of some Real variables. Used by tests/test_thirdparty.py to check that the
 * FMUs run in libcosim without any environment set-up (the FMUs' status shim loads Python).
 *
 * usage: cosim_host LIBCOSIMC.so OSP_FOLDER STOP_SECONDS SLAVE VR [VR...]
 *   prints one line: the values of the value references VR... of the slave SLAVE at the stop
 *   time (%.17g, separated by spaces).
 * exit codes: 0 ok, 2 usage, 3 dlopen/dlsym failed, 5 a libcosim call failed (its message on
 * stderr). libcosim's calls return -1 on failure (libcosimpy: CosimConstants.failure).
 *
 * The few declarations of libcosim's C API (cosim.h) it needs are repeated here.
 */
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct cosim_execution_s cosim_execution;
typedef struct cosim_observer_s cosim_observer;
typedef struct {
    char name[1024]; /* SLAVE_NAME_MAX_SIZE */
    int index;
} cosim_slave_info;

typedef cosim_execution* (*OspCreate)(const char*, int, int64_t);
typedef cosim_observer* (*ObserverCreate)(void);
typedef int (*AddObserver)(cosim_execution*, cosim_observer*);
typedef int (*SimulateUntil)(cosim_execution*, int64_t);
typedef int (*NumSlaves)(cosim_execution*);
typedef int (*SlaveInfos)(cosim_execution*, cosim_slave_info*, size_t);
typedef int (*GetReal)(cosim_observer*, int, const uint32_t*, size_t, double*);
typedef int (*Destroy)(void*);
typedef const char* (*LastError)(void);
typedef void (*LogLevel)(int);

static void* lib;

static void* sym(const char* name) {
    void* f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s in libcosimc\n", name);
        exit(3);
    }
    return f;
}

static int fail(const char* what) {
    fprintf(stderr, "%s failed: %s\n", what, ((LastError)sym("cosim_last_error_message"))());
    return 5;
}

int main(int argc, char** argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: %s LIBCOSIMC.so OSP_FOLDER STOP_SECONDS SLAVE VR...\n", argv[0]);
        return 2;
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 3;
    }
    ((LogLevel)sym("cosim_log_set_output_level"))(3); /* warnings and worse */
    cosim_execution* ex = ((OspCreate)sym("cosim_osp_config_execution_create"))(argv[2], 0, 0);
    if (!ex) return fail("cosim_osp_config_execution_create");
    cosim_observer* obs = ((ObserverCreate)sym("cosim_last_value_observer_create"))();
    if (!obs || ((AddObserver)sym("cosim_execution_add_observer"))(ex, obs) < 0)
        return fail("cosim_execution_add_observer");
    int64_t stop = (int64_t)(atof(argv[3]) * 1e9 + 0.5);
    if (((SimulateUntil)sym("cosim_execution_simulate_until"))(ex, stop) < 0)
        return fail("cosim_execution_simulate_until");
    int n = ((NumSlaves)sym("cosim_execution_get_num_slaves"))(ex);
    cosim_slave_info* infos = calloc((size_t)(n > 0 ? n : 1), sizeof *infos);
    if (!infos || ((SlaveInfos)sym("cosim_execution_get_slave_infos"))(ex, infos, (size_t)n) < 0)
        return fail("cosim_execution_get_slave_infos");
    int slave = -1;
    for (int i = 0; i < n; i++)
        if (strcmp(infos[i].name, argv[4]) == 0) slave = infos[i].index;
    if (slave < 0) {
        fprintf(stderr, "no slave named %s\n", argv[4]);
        return 2;
    }
    size_t nv = (size_t)(argc - 5);
    uint32_t* vr = calloc(nv, sizeof *vr);
    double* values = calloc(nv, sizeof *values);
    if (!vr || !values) return 2;
    for (size_t i = 0; i < nv; i++) vr[i] = (uint32_t)strtoul(argv[5 + i], NULL, 10);
    if (((GetReal)sym("cosim_observer_slave_get_real"))(obs, slave, vr, nv, values) < 0)
        return fail("cosim_observer_slave_get_real");
    for (size_t i = 0; i < nv; i++) printf(i ? " %.17g" : "%.17g", values[i]);
    printf("\n");
    ((Destroy)sym("cosim_execution_destroy"))(ex);
    ((Destroy)sym("cosim_observer_destroy"))(obs);
    free(infos);
    free(vr);
    free(values);
    return 0;
}
