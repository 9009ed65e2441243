/*
 * The status shim's shared declarations (fmus/status_shim.c has the overview). The shim is one
 * shared library compiled from four files by role (fmus/build.py, SHIM_SOURCES):
 *   status_shim.c    the FMI functions: instances, logging and statuses, instantiation, the
 *                    calls whose status follows the messages, plain forwarding;
 *   shim_python.c    the Python runtime in a native host, and pythonfmu's binary;
 *   shim_location.c  the resource location (file: URIs) and the resources folder's identity;
 *   shim_state.c     the FMU-state registry and the serialized form.
 * This header holds the build's defines (passed with -D by fmus/build.py), the instance, and
 * what each file offers the others. Everything but the fmi2* functions (EXPORT) stays inside
 * the library (-fvisibility=hidden).
 */
#ifndef AUV_STATUS_SHIM_H
#define AUV_STATUS_SHIM_H

#ifndef _GNU_SOURCE
#define _GNU_SOURCE
#endif
#include <ctype.h>
#include <dlfcn.h>
#include <langinfo.h>
#include <locale.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>

#ifndef FMI_STATUS_VR
#error "FMI_STATUS_VR must be defined"
#endif
#ifndef FMU_MAX_VR
#error "FMU_MAX_VR must be defined (the largest value reference of modelDescription.xml)"
#endif
#ifndef FMU_GUID
#error "FMU_GUID must be defined (the guid of modelDescription.xml, as a string literal)"
#endif

#ifndef FMU_MODEL_ID
#define FMU_MODEL_ID "?" /* the model identifier (named in FMU-state messages) */
#endif
#ifndef FMU_IDENTITY_FILE
/* the file of the resources folder naming the FMU it belongs to (fmus/build.py, IDENTITY_FILE) */
#define FMU_IDENTITY_FILE "fmu_identity.txt"
#endif

#define EXPORT __attribute__((visibility("default")))

#include "fmi2_types.h"

/* ---- pythonfmu's binary (shim_python.c) ------------------------------------------------- */
extern void* inner;
void* load_inner(char* err, size_t n);

/* the inner function, looked up once (GNU statement expression) */
#define INNER(name) ({                                                    \
    static __typeof__(&name) fn_ = NULL;                                  \
    if (!fn_) fn_ = (__typeof__(&name))dlsym(inner, #name);               \
    fn_; })

/* ---- the Python runtime (shim_python.c) ------------------------------------------------- */
int ensure_python(char* info, size_t ni, char* err, size_t n);
void restore_python_home(void);

/* ---- one instance (status_shim.c) ------------------------------------------------------- */
#define MAGIC 0x53484d31u /* "SHM1" */

typedef struct {
    unsigned magic;
    fmi2Component inner;          /* pythonfmu's instance */
    fmi2CallbackFunctions host;   /* the host's callbacks (a copy) */
    fmi2CallbackFunctions wrapped; /* given to pythonfmu: our logger, this struct as environment */
    char* name;
    int logging_on;               /* fmi2Instantiate's loggingOn / fmi2SetDebugLogging */
    size_t n_categories;          /* 0: all categories */
    char** categories;
    unsigned long errors;         /* error and fatal messages pythonfmu logged so far */
} Instance;

Instance* get(fmi2Component c);
void free_instance_struct(Instance* s);
int is_utf8(const char* text);
void shim_log(Instance* s, fmi2Status status, const char* fmt, ...)
    __attribute__((format(printf, 3, 4)));
void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                 fmi2String category, fmi2String message, ...);

/* A call that logged an error (the adapters log instead of raising) returns fmi2Error. */
#define CHECKED(s, call) ({                                               \
    unsigned long before_ = (s)->errors;                                  \
    fmi2Status st_ = (call);                                              \
    (st_ <= fmi2Warning && (s)->errors != before_) ? fmi2Error : st_; })

#define GET_INSTANCE(c) \
    Instance* s = get(c); \
    if (!s) return fmi2Error

#define NEED(cond, fn, what)                                                      \
    do {                                                                          \
        if (!(cond)) {                                                            \
            shim_log(s, fmi2Error, "%s: %s is NULL", fn, what);                   \
            return fmi2Error;                                                     \
        }                                                                         \
    } while (0)

/* ---- the resource location (shim_location.c) -------------------------------------------- */
char* resource_folder(const char* uri, char* err, size_t n);

/* ---- FMU state (shim_state.c) ----------------------------------------------------------- */
void drop_states_of(Instance* s); /* the FMU states an instance made, freed with it */

#endif
