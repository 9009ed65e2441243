/*
 * FMI 2.0 status shim for the pythonfmu FMUs of this project (Linux).
 *
 * This shared library is the FMU's binary (binaries/linux64/<modelIdentifier>.so). It loads
 * pythonfmu's own binary, shipped next to it as pythonfmu-export.so, and stands between the
 * host and it, because pythonfmu 0.7 cannot return fmi2Error from Python and crashes on several
 * kinds of host input. What it adds (docs/fmu-status.md lists every status):
 *
 *   - fmi2Instantiate: checks what pythonfmu would crash on or ignore, and returns NULL with a
 *     logged reason: the instance name (non-empty UTF-8), the FMU type, the GUID (FMU_GUID,
 *     baked in at build time from modelDescription.xml), the resource location (every file:
 *     URI form of FMI 2.0 and RFC 8089 is accepted: file:///abs, file:/abs,
 *     file://localhost/abs, percent-encoded characters; it is decoded, the folder must exist
 *     and hold the FMU's slave module, and pythonfmu gets the file:///abs form it
 *     understands); and the folder must be this FMU's own: its fmu_identity.txt, written by
 *     fmus/build.py, must name this FMU's GUID and model identifier (issue #18 S14: the
 *     controller's binary given the plant's resources would run the plant's model).
 *   - The Python runtime (native hosts need no LD_PRELOAD, no PYTHONHOME): before loading
 *     pythonfmu's binary, whose Py* symbols are undefined, fmi2Instantiate makes sure a
 *     libpython is in the process: the host's if it has one, else $AUV_FMU_LIBPYTHON, the
 *     build interpreter's (PY_BUILD_LIBPYTHON) or libpythonX.Y.so.1.0 / .so from the loader's
 *     path, of version PY_BUILD_VERSION, loaded RTLD_GLOBAL; and it sets PYTHONHOME for the
 *     interpreter's start when none is given ($AUV_FMU_PYTHONHOME, PY_BUILD_HOME, the
 *     library's prefix), putting the host's environment back once the interpreter runs.
 *     Without one, or with an unusable override or home: NULL and a logged reason that names
 *     the Python needed and the variables (see "the Python runtime" below).
 *   - Logging: pythonfmu passes every message as the printf *format* of the host's logger, so a
 *     '%' in a message (a parameter value, an instance name) crashed the host. The shim hands
 *     pythonfmu its own logger, which renders the text ("%%" -> '%', nothing else is a
 *     conversion) and calls the host's logger with the format "%s". Errors and fatal messages
 *     always reach the host (they are the reasons of failed calls); others follow loggingOn and
 *     fmi2SetDebugLogging, which the shim implements (pythonfmu always logs to the shim).
 *   - Statuses: a call during which the FMU logged an error returns fmi2Error (pythonfmu returns
 *     fmi2OK: the Python adapters never raise, they log; see fmus/slave_base.py). The shim
 *     counts the error messages its logger sees, so the success path costs one comparison and
 *     no extra call into Python. fmi2ExitInitializationMode also reads the adapter's Integer
 *     `fmi_status` (value reference FMI_STATUS_VR). fmi2DoStep returns fmi2Error where pythonfmu
 *     returns fmi2Discard (the adapters fail a step only for errors), and refuses a
 *     non-finite communication point or a step size that is not positive and finite.
 *   - fmi2GetFMUstate and the other five FMU-state functions (canGetAndSetFMUstate and
 *     canSerializeFMUstate = true): forwarded to pythonfmu, whose Python side saves the
 *     adapter's whole state. The shim keeps a registry of the states it handed out (a NULL,
 *     freed or foreign state is refused, never dereferenced), frees an instance's states with
 *     it, and wraps the serialized bytes in a header it checks itself (magic, version, this
 *     FMU's GUID and model identifier, length, CRC-32): a blob of another FMU, a truncated,
 *     altered or empty one is fmi2Error with the reason; see "FMU state" below.
 *   - Value references beyond the FMU's largest (FMU_MAX_VR, baked in at build time): named
 *     by the shim (pythonfmu would name one >= 2**31 as a negative number) and never
 *     forwarded; a getter still reads the valid references of the same call.
 *   - NULL instance, NULL arrays with n > 0, NULL out-pointers, a NULL or non-UTF-8 string in
 *     fmi2SetString: fmi2Error (logged when the instance is known) instead of a crash.
 * Built by fmus/build.py with the system C compiler.
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <pthread.h>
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

/* ---- the Python runtime ---------------------------------------------------------------------
 * pythonfmu's binary has undefined Py* symbols and no NEEDED entry for libpython: it loads only
 * into a process that already has libpython in its global symbol scope. Before loading it the
 * shim makes sure one is there (ensure_python):
 *   1. Py_IsInitialized is already in the process (a Python host such as fmpy, or a host started
 *      with LD_PRELOAD=libpython...): it is used as it is, whatever its version.
 *   2. Otherwise the shim loads a libpython with RTLD_GLOBAL (and never unloads it), the first
 *      of: $AUV_FMU_LIBPYTHON (a path; if set, nothing else is tried), PY_BUILD_LIBPYTHON (the
 *      libpython of the interpreter that built the FMU, baked in by fmus/build.py), the sonames
 *      libpythonX.Y.so.1.0 and libpythonX.Y.so (the dynamic loader's search path). A candidate
 *      must export Py_GetVersion, Py_IsInitialized and Py_Initialize and be version
 *      PY_BUILD_VERSION (X.Y); else it is refused with the reason.
 *   3. If the interpreter is not initialized yet (pythonfmu calls Py_Initialize, which reads
 *      PYTHONHOME, in its first fmi2Instantiate), its home: an explicit PYTHONHOME is kept (and
 *      checked: a home without a standard library makes Py_Initialize abort the process);
 *      else $AUV_FMU_PYTHONHOME, else PY_BUILD_HOME when the library is the build's, else the
 *      prefix above the library that holds lib/pythonX.Y/os.py. The shim sets PYTHONHOME for
 *      the interpreter's start (setenv; Py_Initialize reads it once) and puts the host's
 *      environment back once the interpreter has started. In the C or POSIX locale (as under
 *      `env -i`) it also turns on the interpreter's UTF-8 mode (python_utf8_mode), without
 *      which an FMU in a folder with a non-ASCII name cannot be loaded.
 */
#ifndef PY_BUILD_VERSION
#error "PY_BUILD_VERSION must be defined (major.minor of the Python that built the FMU)"
#endif
#ifndef PY_BUILD_LIBPYTHON
#error "PY_BUILD_LIBPYTHON must be defined (the build Python's libpython, \"\" if it has none)"
#endif
#ifndef PY_BUILD_HOME
#error "PY_BUILD_HOME must be defined (sys.base_prefix of the Python that built the FMU)"
#endif

#define LIBPYTHON_ENV "AUV_FMU_LIBPYTHON"
#define PYTHONHOME_ENV "AUV_FMU_PYTHONHOME"

typedef int (*PyIsInitializedFn)(void);
typedef const char* (*PyGetVersionFn)(void);

static int python_ready = 0; /* the runtime is in the process and has its home */
/* PYTHONHOME as the host had it, while the shim's own value is set for Py_Initialize (which
 * reads it once); put back once the interpreter has started (restore_python_home) */
static int home_set = 0, home_was_set = 0;
static char home_before[4096];

static void set_python_home(const char* home) {
    const char* before = getenv("PYTHONHOME");
    home_was_set = before != NULL;
    snprintf(home_before, sizeof home_before, "%s", before ? before : "");
    setenv("PYTHONHOME", home, 1);
    home_set = 1;
}

/* "3.11" of a version text such as "3.11.7 (main, ...)" (at most 15 characters) */
static void major_minor(const char* version, char out[16]) {
    size_t j = 0;
    int dots = 0;
    for (const char* p = version ? version : ""; *p && j < 15; p++) {
        if (*p == '.' && ++dots == 2) break;
        if (*p != '.' && !isdigit((unsigned char)*p)) break;
        out[j++] = *p;
    }
    out[j] = '\0';
}

/* 1 if `home` (PYTHONHOME syntax: PREFIX or PREFIX:EXEC_PREFIX) holds the standard library of
 * Python `mm` (lib or lib64 /pythonX.Y/os.py, or lib/pythonXY.zip) */
static int has_stdlib(const char* home, const char* mm) {
    char prefix[4096], file[4200], nodot[16];
    struct stat st;
    snprintf(prefix, sizeof prefix, "%s", home);
    prefix[strcspn(prefix, ":")] = '\0';
    size_t j = 0;
    for (const char* p = mm; *p && j < sizeof nodot - 1; p++)
        if (*p != '.') nodot[j++] = *p;
    nodot[j] = '\0';
    static const char* const libdirs[] = {"lib", "lib64"};
    for (size_t i = 0; i < 2; i++) {
        snprintf(file, sizeof file, "%s/%s/python%s/os.py", prefix, libdirs[i], mm);
        if (stat(file, &st) == 0 && S_ISREG(st.st_mode)) return 1;
        snprintf(file, sizeof file, "%s/%s/python%s.zip", prefix, libdirs[i], nodot);
        if (stat(file, &st) == 0 && S_ISREG(st.st_mode)) return 1;
    }
    return 0;
}

static int same_file(const char* a, const char* b) {
    struct stat sa, sb;
    return a && b && *a && *b && stat(a, &sa) == 0 && stat(b, &sb) == 0 &&
           sa.st_dev == sb.st_dev && sa.st_ino == sb.st_ino;
}

/* The installation prefix of a libpython file: the nearest folder above it (at most four
 * levels) that holds the standard library of Python `mm`; 0 if none. */
static int prefix_of(const char* lib_file, const char* mm, char* out, size_t n) {
    char real[4096];
    if (!realpath(lib_file, real)) return 0;
    for (int level = 0; level < 4; level++) {
        char* slash = strrchr(real, '/');
        if (!slash || slash == real) return 0;
        *slash = '\0';
        if (has_stdlib(real, mm)) {
            snprintf(out, n, "%s", real);
            return 1;
        }
    }
    return 0;
}

/* Load one libpython candidate: the handle (RTLD_GLOBAL, never unloaded) or NULL and why. It is
 * opened RTLD_LOCAL first, so that a refused library leaves nothing in the global scope. */
static void* open_libpython(const char* path, char* why, size_t n) {
    dlerror();
    void* h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        const char* e = dlerror();
        snprintf(why, n, "%s", e ? e : "dlopen failed without a reason");
        return NULL;
    }
    PyGetVersionFn version = (PyGetVersionFn)dlsym(h, "Py_GetVersion");
    if (!version || !dlsym(h, "Py_IsInitialized") || !dlsym(h, "Py_Initialize")) {
        snprintf(why, n, "%s is not a Python runtime library (it does not export "
                 "Py_GetVersion, Py_IsInitialized and Py_Initialize)", path);
        dlclose(h);
        return NULL;
    }
    char mm[16];
    major_minor(version(), mm);
    if (strcmp(mm, PY_BUILD_VERSION) != 0) {
        snprintf(why, n, "%s is Python %s, but this FMU needs Python " PY_BUILD_VERSION, path,
                 *mm ? mm : "of an unknown version");
        dlclose(h);
        return NULL;
    }
    void* g = dlopen(path, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD | RTLD_NODELETE);
    dlclose(h);
    if (!g) {
        const char* e = dlerror();
        snprintf(why, n, "%s could not be made global: %s", path, e ? e : "(no reason)");
        return NULL;
    }
    return g;
}

/* Find or load a libpython (see the notes above); 1 if it is loaded (`how`: which candidate),
 * else 0 and the reason. */
static int load_libpython(const char** how, char* err, size_t n) {
    char why[1200];
    const char* override = getenv(LIBPYTHON_ENV);
    if (override && *override) {
        *how = "loaded by the FMU from " LIBPYTHON_ENV;
        if (open_libpython(override, why, sizeof why)) return 1;
        snprintf(err, n, "fmi2Instantiate: " LIBPYTHON_ENV "=%.1500s cannot be used: %s. Set "
                 LIBPYTHON_ENV " to the shared library of a CPython " PY_BUILD_VERSION
                 " (libpython" PY_BUILD_VERSION ".so), or unset it to use %s", override, why,
                 *PY_BUILD_LIBPYTHON ? "the build's " PY_BUILD_LIBPYTHON
                                     : "libpython" PY_BUILD_VERSION ".so.1.0 (loader's path)");
        return 0;
    }
    static const char* const candidates[] = {
        PY_BUILD_LIBPYTHON, "libpython" PY_BUILD_VERSION ".so.1.0",
        "libpython" PY_BUILD_VERSION ".so"};
    static const char* const hows[] = {
        "loaded by the FMU (the build's libpython)",
        "loaded by the FMU (libpython" PY_BUILD_VERSION ".so.1.0 from the loader's path)",
        "loaded by the FMU (libpython" PY_BUILD_VERSION ".so from the loader's path)"};
    char tried[3200] = "";
    size_t used = 0;
    for (size_t i = 0; i < sizeof candidates / sizeof *candidates; i++) {
        const char* path = candidates[i];
        struct stat st;
        if (!*path) continue;
        if (strchr(path, '/') && stat(path, &st) != 0) {
            snprintf(why, sizeof why, "%s does not exist", path);
        } else if (open_libpython(path, why, sizeof why)) {
            *how = hows[i];
            return 1;
        }
        if (used < sizeof tried)
            used += (size_t)snprintf(tried + used, sizeof tried - used, "%s%s", used ? "; " : "",
                                     why);
    }
    snprintf(err, n, "fmi2Instantiate: no Python " PY_BUILD_VERSION " runtime: this FMU runs "
             "its model in CPython " PY_BUILD_VERSION " (pythonfmu) and needs that Python's "
             "shared library (built with %s). Tried: %s. Install CPython " PY_BUILD_VERSION
             " with its shared library libpython" PY_BUILD_VERSION ".so, or point the FMU at "
             "one: " LIBPYTHON_ENV "=/path/to/libpython" PY_BUILD_VERSION ".so (and "
             PYTHONHOME_ENV "=its prefix if it cannot find its standard library)",
             *PY_BUILD_LIBPYTHON ? PY_BUILD_LIBPYTHON : "a Python without a shared library",
             tried);
    return 0;
}

/* Give a not yet initialized interpreter its home (PYTHONHOME); 0 and the reason if the home
 * it would get has no standard library (Py_Initialize would abort the process). `info`: what
 * it chose. */
static int python_home(const char* lib_file, const char* mm, char* info, size_t ni, char* err,
                       size_t n) {
    char home[4096];
    const char* explicit_home = getenv("PYTHONHOME");
    const char* ours = getenv(PYTHONHOME_ENV);
    const char* source;
    int from_ours = 0;
    if (explicit_home && *explicit_home) {
        snprintf(home, sizeof home, "%s", explicit_home);
        source = "PYTHONHOME";
    } else if (ours && *ours) {
        snprintf(home, sizeof home, "%s", ours);
        source = PYTHONHOME_ENV;
        from_ours = 1;
    } else {
        const char* base = lib_file ? strrchr(lib_file, '/') : NULL;
        base = base ? base + 1 : lib_file;
        if (!base || strncmp(base, "libpython", 9) != 0) {
            snprintf(info, ni, "PYTHONHOME unset (Python is linked into the host)");
            return 1; /* Python is linked into the executable: its own business */
        }
        if (*PY_BUILD_HOME && same_file(lib_file, PY_BUILD_LIBPYTHON) &&
            has_stdlib(PY_BUILD_HOME, mm)) {
            snprintf(home, sizeof home, "%s", PY_BUILD_HOME);
            source = "the build's home";
        } else if (prefix_of(lib_file, mm, home, sizeof home)) {
            source = "the library's prefix";
        } else {
            snprintf(info, ni, "PYTHONHOME unset (no lib/python%s/os.py above the library: "
                     "Python's own search)", mm);
            return 1;
        }
        set_python_home(home);
        snprintf(info, ni, "PYTHONHOME=%.1500s set by the FMU (%s)", home, source);
        return 1;
    }
    if (!has_stdlib(home, mm)) {
        snprintf(err, n, "fmi2Instantiate: %s=%.1500s is not the home of the Python %s "
                 "runtime (%.1500s): it has no lib/python%s/os.py, so the interpreter would not "
                 "start. Set it to that Python's installation prefix (sys.base_prefix), or "
                 "unset it",
                 source, home, mm, lib_file ? lib_file : "linked into the host", mm);
        return 0;
    }
    if (from_ours) {
        set_python_home(home);
        snprintf(info, ni, "PYTHONHOME=%.1500s set by the FMU (from " PYTHONHOME_ENV ")", home);
    } else {
        snprintf(info, ni, "PYTHONHOME=%.1500s (given)", home);
    }
    return 1;
}

/* The locale named by the environment, as setlocale(LC_CTYPE, "") would take it: LC_ALL, else
 * LC_CTYPE, else LANG ("" when none is set) */
static const char* environment_locale(void) {
    static const char* const names[] = {"LC_ALL", "LC_CTYPE", "LANG"};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        const char* v = getenv(names[i]);
        if (v && *v) return v;
    }
    return "";
}

/* Before an interpreter the shim found uninitialized starts: its UTF-8 mode (PEP 540) where
 * the environment's locale is C or POSIX (or none), or PYTHONUTF8=1 asks for it. pythonfmu
 * starts it with Py_Initialize, which ignores PYTHONUTF8 and, in the C locale, encodes file
 * names as ASCII: the resources folder of an FMU under a non-ASCII folder then fails with
 * UnicodeEncodeError (the `python` program itself switches to UTF-8 there, PEP 538/540).
 * Py_UTF8Mode is the one switch Py_Initialize reads. `info` gets what was done, or "". */
static void python_utf8_mode(char* info, size_t ni) {
    const char* asked = getenv("PYTHONUTF8");
    const char* loc = environment_locale();
    const char* why = NULL;
    info[0] = '\0';
    if (asked && *asked) {
        if (strcmp(asked, "1") == 0) why = "PYTHONUTF8=1";
    } else if (!*loc || strcmp(loc, "C") == 0 || strcmp(loc, "POSIX") == 0) {
        why = "the C locale would make the interpreter's file names ASCII";
    }
    if (!why) return;
    int* mode = (int*)dlsym(RTLD_DEFAULT, "Py_UTF8Mode");
    if (!mode) return; /* a Python without the switch: its own default */
    *mode = 1;
    snprintf(info, ni, "; UTF-8 mode set by the FMU (%s)", why);
}

/* The Python runtime pythonfmu's binary needs, in the process (see the notes above): 1 if it
 * is there, else 0 and the reason. `info` (empty if there was nothing to do: a Python host)
 * says which runtime and home, for the log. Called under python_lock. */
static int ensure_python_locked(char* info, size_t ni, char* err, size_t n) {
    info[0] = '\0';
    if (python_ready) return 1;
    PyIsInitializedFn is_initialized =
        (PyIsInitializedFn)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (is_initialized && is_initialized()) { /* a Python host: nothing to do */
        python_ready = 1;
        return 1;
    }
    const char* how = "already in the process (preloaded or linked into the host)";
    if (!is_initialized) {
        if (!load_libpython(&how, err, n)) return 0;
        is_initialized = (PyIsInitializedFn)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
        if (!is_initialized) {
            snprintf(err, n, "fmi2Instantiate: a libpython was loaded but Py_IsInitialized is "
                     "not in the global symbol scope");
            return 0;
        }
    }
    if (!is_initialized()) {
        Dl_info where;
        const char* lib_file = NULL;
        char mm[16] = PY_BUILD_VERSION, home[2048];
        const char* version = "";
        PyGetVersionFn get_version = (PyGetVersionFn)dlsym(RTLD_DEFAULT, "Py_GetVersion");
        if (get_version) {
            version = get_version();
            major_minor(version, mm);
        }
        if (dladdr((void*)is_initialized, &where) && where.dli_fname) lib_file = where.dli_fname;
        if (!python_home(lib_file, mm, home, sizeof home, err, n)) return 0;
        char utf8[128];
        python_utf8_mode(utf8, sizeof utf8);
        snprintf(info, ni, "Python runtime: %.1500s (Python %.*s), %s; %s%s",
                 lib_file ? lib_file : "?", (int)strcspn(version, " "), version, how, home,
                 utf8);
    }
    python_ready = 1;
    return 1;
}

/* Instances may be created from several threads at once: one of them looks for Python (dlopen,
 * setenv), the others wait for its answer. */
static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;

static int ensure_python(char* info, size_t ni, char* err, size_t n) {
    pthread_mutex_lock(&python_lock);
    int ok = ensure_python_locked(info, ni, err, n);
    pthread_mutex_unlock(&python_lock);
    return ok;
}

/* After pythonfmu's fmi2Instantiate: once the interpreter has started, the environment is the
 * host's again (a PYTHONHOME left set would reach the host's child processes, e.g. another
 * Python). */
static void restore_python_home(void) {
    pthread_mutex_lock(&python_lock);
    PyIsInitializedFn is_initialized =
        (PyIsInitializedFn)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (home_set && is_initialized && is_initialized()) {
        if (home_was_set) setenv("PYTHONHOME", home_before, 1);
        else unsetenv("PYTHONHOME");
        home_set = 0;
    }
    pthread_mutex_unlock(&python_lock);
}

/* ---- pythonfmu's binary ------------------------------------------------------------------- */
static void* inner = NULL;

static void* load_inner(char* err, size_t n) {
    if (inner) return inner;
    Dl_info info;
    if (!dladdr((void*)&load_inner, &info) || !info.dli_fname) {
        snprintf(err, n, "status shim: cannot locate its own file");
        return NULL;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s", info.dli_fname);
    char* slash = strrchr(path, '/');
    size_t dir = slash ? (size_t)(slash - path + 1) : 0;
    snprintf(path + dir, sizeof path - dir, "pythonfmu-export.so");
    inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!inner) snprintf(err, n, "status shim: cannot load %s: %s", path, dlerror());
    return inner;
}

/* When the host unloads this library (dlclose), unload pythonfmu's too: a host that loads the
 * FMU again from another folder must not accumulate copies (and their interpreter threads). */
__attribute__((destructor)) static void unload_inner(void) {
    if (inner) {
        dlclose(inner);
        inner = NULL;
    }
}

/* the inner function, looked up once (GNU statement expression) */
#define INNER(name) ({                                                    \
    static __typeof__(&name) fn_ = NULL;                                  \
    if (!fn_) fn_ = (__typeof__(&name))dlsym(inner, #name);               \
    fn_; })

/* ---- one instance ---------------------------------------------------------------------------- */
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

static const char* default_category(fmi2Status s) {
    switch (s) {
        case fmi2OK: return "logAll";
        case fmi2Warning: return "logStatusWarning";
        case fmi2Discard: return "logStatusDiscard";
        case fmi2Error: return "logStatusError";
        default: return "logStatusFatal";
    }
}

static int category_enabled(const Instance* s, fmi2Status status, const char* category) {
    if (status >= fmi2Error) return 1; /* the reason of a failed call always reaches the host */
    if (!s->logging_on) return 0;
    if (s->n_categories == 0) return 1;
    for (size_t i = 0; i < s->n_categories; i++)
        if (strcmp(s->categories[i], category) == 0 || strcmp(s->categories[i], "logAll") == 0)
            return 1;
    return 0;
}

/* Send text to the host's logger verbatim (as the argument of "%s", never as a format). */
static void emit(const Instance* s, fmi2Status status, const char* category, const char* text) {
    if (!s->host.logger) return;
    if (!category || !*category) category = default_category(status);
    if (!category_enabled(s, status, category)) return;
    s->host.logger(s->host.componentEnvironment, s->name, status, category, "%s", text);
}

/* A message of the shim itself (formatted here, then sent verbatim). */
static void shim_log(Instance* s, fmi2Status status, const char* fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void shim_log(Instance* s, fmi2Status status, const char* fmt, ...) {
    char text[4608]; /* the longest: the Python runtime's reasons (ensure_python) */
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    if (status >= fmi2Error) s->errors++;
    emit(s, status, default_category(status), text);
}

/* The logger pythonfmu calls: its messages are printf formats without arguments (the adapters
 * escape '%' as "%%"); render them ("%%" -> '%', any other '%' kept as it is). */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...) {
    Instance* s = (Instance*)env;
    (void)name;
    if (!s) return;
    if (status >= fmi2Error) s->errors++;
    if (!message) message = "";
    size_t n = strlen(message);
    char* text = (char*)malloc(n + 1);
    if (!text) {
        emit(s, status, category, message);
        return;
    }
    size_t j = 0;
    for (size_t i = 0; i < n; i++) {
        text[j++] = message[i];
        if (message[i] == '%' && message[i + 1] == '%') i++;
    }
    text[j] = '\0';
    emit(s, status, category, text);
    free(text);
}

static Instance* get(fmi2Component c) {
    Instance* s = (Instance*)c;
    return (s && s->magic == MAGIC && s->inner) ? s : NULL;
}

static void free_instance_struct(Instance* s) {
    if (!s) return;
    s->magic = 0;
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    free(s->name);
    free(s);
}

/* pythonfmu converts names, paths and String values to Python str without checking: text that
 * is not UTF-8 crashes fmi2Instantiate and makes fmi2SetString fatal. Strict UTF-8 (RFC 3629). */
static int is_utf8(const char* text) {
    const unsigned char* p = (const unsigned char*)text;
    while (*p) {
        unsigned c = *p++;
        int more;
        unsigned min;
        if (c < 0x80) continue;
        if ((c & 0xE0) == 0xC0) more = 1, min = 0x80, c &= 0x1F;
        else if ((c & 0xF0) == 0xE0) more = 2, min = 0x800, c &= 0x0F;
        else if ((c & 0xF8) == 0xF0) more = 3, min = 0x10000, c &= 0x07;
        else return 0;
        while (more--) {
            if ((*p & 0xC0) != 0x80) return 0;
            c = (c << 6) | (*p++ & 0x3F);
        }
        if (c < min || c > 0x10FFFF || (c >= 0xD800 && c <= 0xDFFF)) return 0;
    }
    return 1;
}

/* ---- the resource location ------------------------------------------------------------------
 * The folder is decoded from the URI (resource_folder) and must be this FMU's own resources
 * folder: it holds the slave module pythonfmu loads, and (issue #18 S14) its FMU_IDENTITY_FILE
 * names this FMU. pythonfmu runs whatever slave module the folder names, so the controller's
 * binary given the plant's resources folder would run the plant's model under the
 * controller's GUID. fmus/build.py writes resources/fmu_identity.txt into every FMU:
 *     # comment lines
 *     modelIdentifier=AntsmcController
 *     guid={...}
 * and the shim compares it with what it was compiled with (FMU_GUID, FMU_MODEL_ID): the GUID
 * must be this FMU's, and so must the model identifier when the shim knows it (a shim compiled
 * without FMU_MODEL_ID checks the GUID only, which is unique per build anyway). A missing or
 * unreadable file, a file without both keys, or another FMU's (or another build's) identity is
 * refused, naming the folder, the expected and the found identity. */
static int hex(int c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* `value` (one line of FMU_IDENTITY_FILE, any bytes) as printable ASCII for a message: at most
 * `n` - 1 characters, anything else as '?' (the file is not trusted). */
static void printable(const char* value, char* out, size_t n) {
    size_t j = 0;
    for (const unsigned char* p = (const unsigned char*)value; *p && j + 1 < n; p++)
        out[j++] = (*p >= 32 && *p < 127) ? (char)*p : '?';
    out[j] = '\0';
}

/* Issue #18 S14: 1 if the resources folder `folder` (given as `uri`) belongs to this FMU, as
 * its FMU_IDENTITY_FILE says (see the notes above); else 0 and the reason in `err`. */
static int resources_are_ours(const char* folder, const char* uri, char* err, size_t n) {
    char file[4200], line[512], guid[256] = "", id[256] = "";
    int has_guid = 0, has_id = 0;
    snprintf(file, sizeof file, "%s/" FMU_IDENTITY_FILE, folder);
    FILE* f = fopen(file, "r");
    if (!f) {
        snprintf(err, n, "the folder '%.1000s' (fmuResourceLocation '%.1000s') is not this "
                 "FMU's resources folder: it has no " FMU_IDENTITY_FILE " naming the FMU it "
                 "belongs to (this FMU: %s, GUID %s; the resources folder of another FMU, "
                 "not built by this project's fmus/build.py)", folder, uri, FMU_MODEL_ID,
                 FMU_GUID);
        return 0;
    }
    /* at most 64 lines of at most 511 bytes: the file is small, a longer one is not ours */
    for (int k = 0; k < 64 && fgets(line, sizeof line, f); k++) {
        line[strcspn(line, "\r\n")] = '\0';
        if (line[0] == '#' || !line[0]) continue;
        if (strncmp(line, "guid=", 5) == 0) {
            printable(line + 5, guid, sizeof guid);
            has_guid = 1;
        } else if (strncmp(line, "modelIdentifier=", 16) == 0) {
            printable(line + 16, id, sizeof id);
            has_id = 1;
        }
    }
    fclose(f);
    if (!has_guid || !has_id) {
        snprintf(err, n, "the folder '%.1000s' (fmuResourceLocation '%.1000s') is not this "
                 "FMU's resources folder: its " FMU_IDENTITY_FILE " names no %s (expected "
                 "modelIdentifier=%s and guid=%s)", folder, uri,
                 !has_id && !has_guid ? "modelIdentifier and no guid"
                 : !has_id ? "modelIdentifier" : "guid", FMU_MODEL_ID, FMU_GUID);
        return 0;
    }
    const int id_known = strcmp(FMU_MODEL_ID, "?") != 0;
    if (strcmp(guid, FMU_GUID) == 0 && (!id_known || strcmp(id, FMU_MODEL_ID) == 0)) return 1;
    const int same_model = id_known && strcmp(id, FMU_MODEL_ID) == 0;
    /* the identities first: a host that shortens the line keeps them */
    snprintf(err, n, "the resources folder belongs to %s %s (GUID %s), not to this FMU %s "
             "(GUID %s) whose binary is loaded: folder '%.1000s' (fmuResourceLocation "
             "'%.1000s'); give this FMU its own resources folder",
             same_model ? "another build of" : "the FMU", id, guid, FMU_MODEL_ID, FMU_GUID,
             folder, uri);
    return 0;
}

/* The local folder of a resource location (malloc'ed, no trailing '/'), or NULL and the reason.
 * Accepted: file:///abs, file://localhost/abs, file:/abs (scheme in any case), with
 * percent-encoding; a plain absolute path (no scheme) is tolerated as it is. */
static char* resource_folder(const char* uri, char* err, size_t n) {
    const char* path;
    int decode = 1;
    if (!uri || !*uri) {
        snprintf(err, n, "fmuResourceLocation is %s; expected a file: URI of the FMU's "
                 "resources folder", uri ? "empty" : "NULL");
        return NULL;
    }
    if (strncasecmp(uri, "file:", 5) == 0) {
        const char* rest = uri + 5;
        if (rest[0] == '/' && rest[1] == '/') {
            const char* auth = rest + 2;
            const char* end = strchr(auth, '/');
            size_t len = end ? (size_t)(end - auth) : strlen(auth);
            if (!end) {
                snprintf(err, n, "fmuResourceLocation '%s' has no path after the host part",
                         uri);
                return NULL;
            }
            if (len != 0 && !(len == 9 && strncasecmp(auth, "localhost", 9) == 0)) {
                snprintf(err, n, "fmuResourceLocation '%s' names the host '%.*s'; only local "
                         "file URIs (file:///path, file://localhost/path) are supported", uri,
                         (int)len, auth);
                return NULL;
            }
            path = end;
        } else if (rest[0] == '/') {
            path = rest;
        } else {
            snprintf(err, n, "fmuResourceLocation '%s' is not an absolute file URI (expected "
                     "file:///absolute/path)", uri);
            return NULL;
        }
    } else if (uri[0] == '/') {
        path = uri; /* not a URI: tolerated as a plain absolute path, not decoded */
        decode = 0;
    } else {
        snprintf(err, n, "fmuResourceLocation '%s' is not a file URI (expected "
                 "file:///absolute/path/resources)", uri);
        return NULL;
    }
    size_t len = strlen(path);
    char* out = (char*)malloc(len + 1);
    if (!out) {
        snprintf(err, n, "out of memory");
        return NULL;
    }
    size_t j = 0;
    for (size_t i = 0; i < len; i++) {
        if (decode && path[i] == '%') {
            int hi = hex((unsigned char)path[i + 1]), lo = hi < 0 ? -1 : hex((unsigned char)path[i + 2]);
            if (hi < 0 || lo < 0 || (hi == 0 && lo == 0)) {
                snprintf(err, n, "fmuResourceLocation '%s' has an invalid percent-encoding at "
                         "position %zu", uri, (size_t)(path - uri) + i);
                free(out);
                return NULL;
            }
            out[j++] = (char)(hi * 16 + lo);
            i += 2;
        } else {
            out[j++] = path[i];
        }
    }
    out[j] = '\0';
    while (j > 1 && out[j - 1] == '/') out[--j] = '\0';
    if (!is_utf8(out)) {
        snprintf(err, n, "fmuResourceLocation '%s' is not UTF-8 text (after decoding)", uri);
        free(out);
        return NULL;
    }
    struct stat st;
    if (stat(out, &st) != 0 || !S_ISDIR(st.st_mode)) {
        snprintf(err, n, "the resources folder '%s' (fmuResourceLocation '%s') %s", out, uri,
                 stat(out, &st) != 0 ? "does not exist" : "is not a folder");
        free(out);
        return NULL;
    }
    if (strstr(out, "%20")) { /* pythonfmu replaces "%20" by a space in what it is given */
        snprintf(err, n, "the resources folder '%s' has \"%%20\" in its path, which pythonfmu "
                 "cannot load from; move the FMU", out);
        free(out);
        return NULL;
    }
    /* pythonfmu reads <folder>/slavemodule.txt and <folder>/<module>.py (it crashes without) */
    char file[4096], module[512] = "";
    snprintf(file, sizeof file, "%s/slavemodule.txt", out);
    FILE* f = fopen(file, "r");
    if (f) {
        if (!fgets(module, sizeof module, f)) module[0] = '\0';
        fclose(f);
    }
    module[strcspn(module, "\r\n")] = '\0';
    snprintf(file, sizeof file, "%s/%s.py", out, module);
    if (!module[0] || stat(file, &st) != 0) {
        snprintf(err, n, "the folder '%s' (fmuResourceLocation '%s') is not this FMU's "
                 "resources folder: %s", out, uri,
                 module[0] ? "the slave module named in slavemodule.txt is missing"
                           : "slavemodule.txt is missing or empty");
        free(out);
        return NULL;
    }
    if (!resources_are_ours(out, uri, err, n)) {
        free(out);
        return NULL;
    }
    return out;
}

/* ---- instantiation ------------------------------------------------------------------------- */
EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions* cb,
                                     fmi2Boolean visible, fmi2Boolean logging) {
    char err[4200] = "";
    Instance* s = (Instance*)calloc(1, sizeof *s);
    if (!s) return NULL;
    s->magic = MAGIC;
    if (cb) s->host = *cb;
    s->logging_on = logging != fmi2False;
    s->name = strdup(name ? name : "");
    char* folder = NULL;
    if (!s->name) {
        free(s);
        return NULL;
    }
    if (!name || !*name || !is_utf8(name)) {
        shim_log(s, fmi2Error, "fmi2Instantiate: the instance name is %s",
                 !name ? "NULL" : *name ? "not UTF-8 text" : "empty");
        goto fail;
    }
    if (type != fmi2CoSimulation) {
        shim_log(s, fmi2Error, "fmi2Instantiate: fmuType %d is not supported: this FMU "
                 "implements co-simulation (fmi2CoSimulation = 1) only", (int)type);
        goto fail;
    }
    if (!guid || strcmp(guid, FMU_GUID) != 0) {
        shim_log(s, fmi2Error, "fmi2Instantiate: GUID '%s' does not match this FMU's GUID '%s' "
                 "(modelDescription.xml); the binary and the model description belong to "
                 "different FMUs or versions", guid ? guid : "(NULL)", FMU_GUID);
        goto fail;
    }
    folder = resource_folder(resources, err, sizeof err);
    if (!folder) {
        shim_log(s, fmi2Error, "fmi2Instantiate: %s", err);
        goto fail;
    }
    char python_info[4200];
    if (!ensure_python(python_info, sizeof python_info, err, sizeof err)) {
        shim_log(s, fmi2Error, "%s", err);
        goto fail;
    }
    if (python_info[0]) shim_log(s, fmi2OK, "%s", python_info);
    if (!load_inner(err, sizeof err)) {
        shim_log(s, fmi2Fatal, "%s", err);
        goto fail;
    }
    size_t len = strlen(folder) + 8;
    char* location = (char*)malloc(len);
    if (!location) goto fail;
    snprintf(location, len, "file://%s", folder);
    s->wrapped.logger = shim_logger;
    s->wrapped.allocateMemory = s->host.allocateMemory;
    s->wrapped.freeMemory = s->host.freeMemory;
    s->wrapped.stepFinished = s->host.stepFinished;
    s->wrapped.componentEnvironment = s;
    /* pythonfmu always logs to the shim, which filters (see category_enabled) */
    s->inner = INNER(fmi2Instantiate)(name, type, guid, location, &s->wrapped, visible, fmi2True);
    free(location);
    free(folder);
    folder = NULL;
    restore_python_home();
    if (!s->inner) goto fail;
    return s;
fail:
    free(folder);
    free_instance_struct(s);
    return NULL;
}

static void drop_states_of(Instance* s); /* the FMU states it made (see "FMU state") */

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Instance* s = get(c);
    if (!s) return;
    drop_states_of(s);
    INNER(fmi2FreeInstance)(s->inner);
    s->inner = NULL;
    free_instance_struct(s);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                      const fmi2String cat[]) {
    Instance* s = get(c);
    if (!s) return fmi2Error;
    if (n > 0 && !cat) {
        shim_log(s, fmi2Error, "fmi2SetDebugLogging: categories is NULL with nCategories = %zu",
                 n);
        return fmi2Error;
    }
    char** copy = n ? (char**)calloc(n, sizeof *copy) : NULL;
    if (n && !copy) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        copy[i] = strdup(cat[i] ? cat[i] : "");
        if (!copy[i]) {
            for (size_t k = 0; k < i; k++) free(copy[k]);
            free(copy);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = copy;
    s->n_categories = n;
    s->logging_on = on != fmi2False;
    return fmi2OK;
}

/* ---- calls whose status follows the messages logged during the call ------------------------ */
EXPORT fmi2Status fmi2GetInteger(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]);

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

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol,
                                      fmi2Real t0, fmi2Boolean sd, fmi2Real t1) {
    GET_INSTANCE(c);
    if (!isfinite(t0)) {
        shim_log(s, fmi2Error, "fmi2SetupExperiment: startTime = %g is not finite", t0);
        return fmi2Error;
    }
    return CHECKED(s, INNER(fmi2SetupExperiment)(s->inner, td, tol, t0, sd, t1));
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GET_INSTANCE(c);
    return CHECKED(s, INNER(fmi2EnterInitializationMode)(s->inner));
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GET_INSTANCE(c);
    fmi2Status st = CHECKED(s, INNER(fmi2ExitInitializationMode)(s->inner));
    if (st <= fmi2Warning) {
        /* the adapter's flag: 3 once a parameter was rejected (also from an earlier call) */
        const fmi2ValueReference vr = FMI_STATUS_VR;
        fmi2Integer flag = 0;
        if (INNER(fmi2GetInteger)(s->inner, &vr, 1, &flag) <= fmi2Warning && flag >= fmi2Error)
            return fmi2Error;
    }
    return st;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    GET_INSTANCE(c);
    return CHECKED(s, INNER(fmi2Terminate)(s->inner));
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    GET_INSTANCE(c);
    return CHECKED(s, INNER(fmi2Reset)(s->inner));
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    GET_INSTANCE(c);
    if (!isfinite(t) || !(h > 0.0) || !isfinite(h) || !isfinite(t + h)) {
        shim_log(s, fmi2Error, "fmi2DoStep: currentCommunicationPoint = %.17g s, "
                 "communicationStepSize = %.17g s: the point must be finite and the step size "
                 "positive and finite", t, h);
        return fmi2Error;
    }
    fmi2Status st = CHECKED(s, INNER(fmi2DoStep)(s->inner, t, h, no_set));
    return st == fmi2Discard ? fmi2Error : st;
}

/* The index of the first value reference beyond this FMU's largest (FMU_MAX_VR), or n if none.
 * pythonfmu converts a value reference to a signed int: 4294967295 would be named as -1, so
 * the shim names it itself (unsigned) and never forwards it. */
static size_t first_unknown_vr(Instance* s, const char* fn, const fmi2ValueReference vr[],
                               size_t n) {
    for (size_t i = 0; i < n; i++)
        if (vr[i] > (fmi2ValueReference)FMU_MAX_VR) {
            shim_log(s, fmi2Error, "%s failed: unknown value reference %u (this FMU has 0 to %u)",
                     fn, vr[i], (unsigned)FMU_MAX_VR);
            return i;
        }
    return n;
}

/* A getter with an unknown value reference: fmi2Error; the valid references are read (their
 * values as without the bad ones: outputs keep their values), the bad ones get `bad`. */
#define GETTER(name, ctype, bad)                                                         \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n,     \
                           ctype v[]) {                                                  \
        GET_INSTANCE(c);                                                                 \
        if (n) {                                                                         \
            NEED(vr, #name, "the value reference array");                                \
            NEED(v, #name, "the value array");                                           \
        }                                                                                \
        size_t bad_ = 0;                                                                 \
        for (size_t i = 0; i < n; i++) bad_ += vr[i] > (fmi2ValueReference)FMU_MAX_VR;   \
        if (!bad_) return CHECKED(s, INNER(name)(s->inner, vr, n, v));                   \
        fmi2ValueReference* good_vr = malloc(n * sizeof *good_vr);                       \
        ctype* good_v = malloc(n * sizeof *good_v);                                      \
        size_t m = 0;                                                                    \
        if (!good_vr || !good_v) {                                                       \
            free(good_vr);                                                               \
            free(good_v);                                                                \
            for (size_t i = 0; i < n; i++) v[i] = (bad);                                 \
            return fmi2Error;                                                            \
        }                                                                                \
        for (size_t i = 0; i < n; i++)                                                   \
            if (vr[i] <= (fmi2ValueReference)FMU_MAX_VR) good_vr[m++] = vr[i];           \
        fmi2Status st = fmi2OK;                                                          \
        if (m) st = CHECKED(s, INNER(name)(s->inner, good_vr, m, good_v));               \
        for (size_t i = 0, j = 0; i < n; i++)                                            \
            v[i] = vr[i] <= (fmi2ValueReference)FMU_MAX_VR ? good_v[j++] : (bad);        \
        free(good_vr);                                                                   \
        free(good_v);                                                                    \
        first_unknown_vr(s, #name, vr, n);                                               \
        return st > fmi2Error ? st : fmi2Error;                                          \
    }

/* A setter with an unknown value reference: fmi2Error; the valid references are forwarded
 * (pythonfmu names their own problems first), the unknown ones are dropped. */
#define SETTER(name, ctype)                                                              \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n,     \
                           const ctype v[]) {                                                  \
        GET_INSTANCE(c);                                                                 \
        if (n) {                                                                         \
            NEED(vr, #name, "the value reference array");                                \
            NEED(v, #name, "the value array");                                           \
        }                                                                                \
        size_t m = 0;                                                                    \
        for (size_t i = 0; i < n; i++) m += vr[i] <= (fmi2ValueReference)FMU_MAX_VR;    \
        if (m == n) return CHECKED(s, INNER(name)(s->inner, vr, n, v));                  \
        fmi2ValueReference* good_vr = malloc(n * sizeof *good_vr);                       \
        ctype* good_v  = malloc(n * sizeof *good_v);                                 \
        fmi2Status st = fmi2OK;                                                          \
        if (good_vr && good_v && m) {                                                    \
            for (size_t i = 0, j = 0; i < n; i++)                                        \
                if (vr[i] <= (fmi2ValueReference)FMU_MAX_VR) {                           \
                    good_vr[j] = vr[i];                                                  \
                    good_v[j++] = v[i];                                                  \
                }                                                                        \
            st = CHECKED(s, INNER(name)(s->inner, good_vr, m, good_v));                  \
        }                                                                                \
        free(good_vr);                                                                   \
        free(good_v);                                                                    \
        first_unknown_vr(s, #name, vr, n);                                               \
        return st > fmi2Error ? st : fmi2Error;                                          \
    }


GETTER(fmi2GetReal, fmi2Real, NAN)
GETTER(fmi2GetInteger, fmi2Integer, 0)
GETTER(fmi2GetBoolean, fmi2Boolean, fmi2False)
GETTER(fmi2GetString, fmi2String, "")
SETTER(fmi2SetReal, fmi2Real)
SETTER(fmi2SetInteger, fmi2Integer)
SETTER(fmi2SetBoolean, fmi2Boolean)

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                const fmi2String v[]) {
    GET_INSTANCE(c);
    if (n) {
        NEED(vr, "fmi2SetString", "the value reference array");
        NEED(v, "fmi2SetString", "the value array");
        for (size_t i = 0; i < n; i++)
            if (!v[i] || !is_utf8(v[i])) {
                shim_log(s, fmi2Error, "fmi2SetString: value %zu (value reference %u) is %s",
                         i, vr[i], v[i] ? "not UTF-8 text" : "a NULL string");
                return fmi2Error;
            }
    }
    size_t m = 0;
    for (size_t i = 0; i < n; i++) m += vr[i] <= (fmi2ValueReference)FMU_MAX_VR;
    if (m == n) return CHECKED(s, INNER(fmi2SetString)(s->inner, vr, n, v));
    /* unknown value references: forward the valid ones (named first), drop the others */
    fmi2ValueReference* good_vr = malloc(n * sizeof *good_vr);
    fmi2String* good_v = malloc(n * sizeof *good_v);
    fmi2Status st = fmi2OK;
    if (good_vr && good_v && m) {
        for (size_t i = 0, j = 0; i < n; i++)
            if (vr[i] <= (fmi2ValueReference)FMU_MAX_VR) {
                good_vr[j] = vr[i];
                good_v[j++] = v[i];
            }
        st = CHECKED(s, INNER(fmi2SetString)(s->inner, good_vr, m, good_v));
    }
    free(good_vr);
    free(good_v);
    first_unknown_vr(s, "fmi2SetString", vr, n);
    return st > fmi2Error ? st : fmi2Error;
}

/* ---- FMU state ------------------------------------------------------------------------------
 * The adapters save their whole state (fmus/slave_base.py, components/state.py); pythonfmu's
 * binary returns the Python object as the fmi2FMUstate. The shim wraps it:
 *   - every state it hands out is a ShimState in a registry (a list under a mutex); a state
 *     pointer that is not in the registry (NULL, freed, of another FMU or library) is refused
 *     with fmi2Error without being dereferenced;
 *   - a state belongs to the instance that made it and is freed with it (fmi2FreeInstance);
 *     any instance of this loaded binary may set it (a copy of the FMU extracted elsewhere
 *     is another library with its own registry: there, serialize);
 *   - the serialized form is the adapter's JSON payload behind a header the shim writes and
 *     checks itself (the static Python methods cannot log):
 *         0  8  magic "AUVFMUST"
 *         8  4  format version (1), little-endian like every field
 *        12  2  length G of the GUID      14  2  length M of the model identifier
 *        16  8  length P of the payload
 *        24  4  CRC-32 (zlib's) of every byte of the blob except these four
 *        28  4  zero
 *        32  G  the GUID of the FMU that wrote it, then M bytes of its model identifier,
 *               then the P bytes of the payload
 *     fmi2DeSerializeFMUstate checks the size, the magic, the version, the lengths, the CRC and
 *     then the GUID (a blob of another FMU or build is named), before pythonfmu sees it. */
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component, fmi2FMUstate*);
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component, fmi2FMUstate);
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component, fmi2FMUstate*);
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component, fmi2FMUstate, size_t*);
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component, fmi2FMUstate, fmi2Byte[], size_t);
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate*);

#define STATE_MAGIC 0x53544d53u /* "SMTS" */
#define BLOB_MAGIC "AUVFMUST"
#define BLOB_VERSION 1u
#define BLOB_HEADER 32u

typedef struct ShimState {
    unsigned magic;
    struct ShimState* next;
    Instance* owner;              /* the instance that made it (freed with it) */
    fmi2FMUstate inner;           /* pythonfmu's state: the Python object */
    unsigned char* blob;          /* cached serialized form (header + payload), or NULL */
    size_t blob_n;
} ShimState;

static ShimState* states = NULL;  /* every live state of this binary */
static pthread_mutex_t states_lock = PTHREAD_MUTEX_INITIALIZER;

/* The registered state `p` points at, or NULL; `p` itself is only compared, never read. */
static ShimState* find_state(const void* p) {
    ShimState* found = NULL;
    pthread_mutex_lock(&states_lock);
    for (ShimState* q = states; q && p; q = q->next)
        if ((const void*)q == p) {
            found = q;
            break;
        }
    pthread_mutex_unlock(&states_lock);
    return found;
}

static ShimState* new_state(Instance* owner, fmi2FMUstate inner_state) {
    ShimState* q = (ShimState*)calloc(1, sizeof *q);
    if (!q) return NULL;
    q->magic = STATE_MAGIC;
    q->owner = owner;
    q->inner = inner_state;
    pthread_mutex_lock(&states_lock);
    q->next = states;
    states = q;
    pthread_mutex_unlock(&states_lock);
    return q;
}

/* Unregister and free `q` (and pythonfmu's object, through `via`, which must be alive). */
static void drop_state(ShimState* q, Instance* via) {
    pthread_mutex_lock(&states_lock);
    for (ShimState** link = &states; *link; link = &(*link)->next)
        if (*link == q) {
            *link = q->next;
            break;
        }
    pthread_mutex_unlock(&states_lock);
    if (q->inner) {
        fmi2FMUstate inner_state = q->inner;
        INNER(fmi2FreeFMUstate)(via->inner, &inner_state);
    }
    free(q->blob);
    q->magic = 0;
    free(q);
}

/* Free every state made by `s` (before `s` is freed). */
static void drop_states_of(Instance* s) {
    for (;;) {
        ShimState* q = NULL;
        pthread_mutex_lock(&states_lock);
        for (ShimState* p = states; p; p = p->next)
            if (p->owner == s) {
                q = p;
                break;
            }
        pthread_mutex_unlock(&states_lock);
        if (!q) return;
        drop_state(q, s);
    }
}

static uint32_t crc32_update(uint32_t crc, const unsigned char* p, size_t n) {
    static uint32_t table[256];
    static int ready = 0;
    if (!ready) { /* idempotent: a race only computes the same table twice */
        for (uint32_t i = 0; i < 256; i++) {
            uint32_t c = i;
            for (int k = 0; k < 8; k++) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
            table[i] = c;
        }
        ready = 1;
    }
    crc = ~crc;
    while (n--) crc = table[(crc ^ *p++) & 0xFF] ^ (crc >> 8);
    return ~crc;
}

/* CRC-32 of a blob without its CRC field (bytes 24..27). */
static uint32_t blob_crc(const unsigned char* b, size_t n) {
    uint32_t crc = crc32_update(0, b, 24);
    return crc32_update(crc, b + 28, n - 28);
}

static void put_le(unsigned char* p, uint64_t v, int n) {
    for (int i = 0; i < n; i++) p[i] = (unsigned char)(v >> (8 * i));
}

static uint64_t get_le(const unsigned char* p, int n) {
    uint64_t v = 0;
    for (int i = n - 1; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

#define STATE_NEED(q, ptr, fn)                                                           \
    ShimState* q = find_state(ptr);                                                      \
    if (!q) {                                                                            \
        shim_log(s, fmi2Error, "%s: %s", fn, (ptr) ? "the FMU state is not one of this FMU " \
                 "(freed, or made by another FMU or another copy of this FMU's binary)"  \
                 : "the FMU state is NULL");                                            \
        return fmi2Error;                                                                \
    }

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* st) {
    GET_INSTANCE(c);
    NEED(st, "fmi2GetFMUstate", "the FMU state pointer");
    ShimState* old = NULL;
    if (*st) { /* FMI 2.0: a state returned before, to be overwritten */
        old = find_state(*st);
        if (!old) {
            shim_log(s, fmi2Error, "fmi2GetFMUstate: *FMUstate is neither NULL nor a state of "
                     "this FMU (freed, or made by another FMU)");
            return fmi2Error;
        }
    }
    fmi2FMUstate inner_state = NULL;
    fmi2Status status = CHECKED(s, INNER(fmi2GetFMUstate)(s->inner, &inner_state));
    if (status > fmi2Warning || !inner_state) {
        if (inner_state) INNER(fmi2FreeFMUstate)(s->inner, &inner_state); /* the marker */
        return status > fmi2Error ? status : fmi2Error;
    }
    if (old) {
        fmi2FMUstate previous = old->inner;
        old->inner = inner_state;
        old->owner = s; /* now this instance's state (freed with it) */
        free(old->blob);
        old->blob = NULL;
        old->blob_n = 0;
        if (previous) INNER(fmi2FreeFMUstate)(s->inner, &previous);
        return status;
    }
    ShimState* q = new_state(s, inner_state);
    if (!q) {
        INNER(fmi2FreeFMUstate)(s->inner, &inner_state);
        shim_log(s, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    *st = (fmi2FMUstate)q;
    return status;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {
    GET_INSTANCE(c);
    STATE_NEED(q, st, "fmi2SetFMUstate");
    return CHECKED(s, INNER(fmi2SetFMUstate)(s->inner, q->inner));
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* st) {
    GET_INSTANCE(c);
    NEED(st, "fmi2FreeFMUstate", "the FMU state pointer");
    if (!*st) return fmi2OK; /* FMI 2.0: a NULL state is ignored */
    STATE_NEED(q, *st, "fmi2FreeFMUstate");
    drop_state(q, s);
    *st = NULL;
    return fmi2OK;
}

/* Make (once) the serialized form of `q`: header + pythonfmu's payload. */
static fmi2Status ensure_blob(Instance* s, ShimState* q, const char* fn) {
    if (q->blob) return fmi2OK;
    size_t n = 0;
    fmi2Status status = CHECKED(s, INNER(fmi2SerializedFMUstateSize)(s->inner, q->inner, &n));
    const size_t guid_n = strlen(FMU_GUID), id_n = strlen(FMU_MODEL_ID);
    if (status > fmi2Warning || n == 0 || n > ((size_t)1 << 40)) {
        shim_log(s, fmi2Error, "%s: the FMU state could not be serialized (the FMU gave %s)",
                 fn, status > fmi2Warning ? "an error" : "no payload");
        return fmi2Error;
    }
    size_t total = BLOB_HEADER + guid_n + id_n + n;
    unsigned char* b = (unsigned char*)malloc(total);
    if (!b) {
        shim_log(s, fmi2Error, "%s: out of memory (%zu bytes)", fn, total);
        return fmi2Error;
    }
    status = CHECKED(s, INNER(fmi2SerializeFMUstate)(s->inner, q->inner,
                                                    (fmi2Byte*)(b + BLOB_HEADER + guid_n + id_n), n));
    if (status > fmi2Warning) {
        free(b);
        shim_log(s, fmi2Error, "%s: the FMU state could not be serialized", fn);
        return fmi2Error;
    }
    memcpy(b, BLOB_MAGIC, 8);
    put_le(b + 8, BLOB_VERSION, 4);
    put_le(b + 12, guid_n, 2);
    put_le(b + 14, id_n, 2);
    put_le(b + 16, n, 8);
    put_le(b + 28, 0, 4);
    memcpy(b + BLOB_HEADER, FMU_GUID, guid_n);
    memcpy(b + BLOB_HEADER + guid_n, FMU_MODEL_ID, id_n);
    put_le(b + 24, blob_crc(b, total), 4);
    q->blob = b;
    q->blob_n = total;
    return status;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t* n) {
    GET_INSTANCE(c);
    NEED(n, "fmi2SerializedFMUstateSize", "the size pointer");
    STATE_NEED(q, st, "fmi2SerializedFMUstateSize");
    fmi2Status status = ensure_blob(s, q, "fmi2SerializedFMUstateSize");
    if (status <= fmi2Warning) *n = q->blob_n;
    return status;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[],
                                        size_t n) {
    GET_INSTANCE(c);
    STATE_NEED(q, st, "fmi2SerializeFMUstate");
    NEED(b || n == 0, "fmi2SerializeFMUstate", "the byte array");
    fmi2Status status = ensure_blob(s, q, "fmi2SerializeFMUstate");
    if (status > fmi2Warning) return status;
    if (n != q->blob_n) {
        shim_log(s, fmi2Error, "fmi2SerializeFMUstate: size %zu is not the state's serialized "
                 "size %zu (fmi2SerializedFMUstateSize)", n, q->blob_n);
        return fmi2Error;
    }
    memcpy(b, q->blob, n);
    return status;
}

/* Why `b` (n bytes) is not a serialized state of this FMU, or NULL; `why` holds the text. */
static const char* blob_problem(const unsigned char* b, size_t n, char* why, size_t w) {
    if (n < BLOB_HEADER) {
        snprintf(why, w, "%zu bytes is shorter than the %u-byte header of a serialized FMU "
                 "state (empty or truncated)", n, BLOB_HEADER);
        return why;
    }
    if (memcmp(b, BLOB_MAGIC, 8) != 0) {
        snprintf(why, w, "the bytes are not a serialized FMU state of this project (bad magic)");
        return why;
    }
    uint64_t version = get_le(b + 8, 4);
    if (version != BLOB_VERSION) {
        snprintf(why, w, "format version %llu is not this FMU's %u",
                 (unsigned long long)version, BLOB_VERSION);
        return why;
    }
    uint64_t guid_n = get_le(b + 12, 2), id_n = get_le(b + 14, 2), payload = get_le(b + 16, 8);
    uint64_t total = BLOB_HEADER + guid_n + id_n;
    if (payload > ((uint64_t)1 << 40) || total + payload != n) {
        snprintf(why, w, "the header announces %llu bytes but %zu were given (truncated or "
                 "extended)", (unsigned long long)(total + payload), n);
        return why;
    }
    uint32_t crc = (uint32_t)get_le(b + 24, 4);
    if (blob_crc(b, n) != crc) {
        snprintf(why, w, "the CRC-32 check fails (the bytes were altered)");
        return why;
    }
    const char* guid = (const char*)b + BLOB_HEADER;
    const char* id = guid + guid_n;
    if (guid_n != strlen(FMU_GUID) || memcmp(guid, FMU_GUID, guid_n) != 0) {
        int same_model = id_n == strlen(FMU_MODEL_ID) && memcmp(id, FMU_MODEL_ID, id_n) == 0;
        snprintf(why, w, "it is a state of %s %.*s (GUID %.*s), not of this FMU %s (GUID %s)",
                 same_model ? "another build of" : "the FMU", (int)id_n, id, (int)guid_n, guid,
                 FMU_MODEL_ID, FMU_GUID);
        return why;
    }
    return NULL;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                          fmi2FMUstate* st) {
    GET_INSTANCE(c);
    NEED(st, "fmi2DeSerializeFMUstate", "the FMU state pointer");
    NEED(b || n == 0, "fmi2DeSerializeFMUstate", "the byte array");
    char why[512];
    const unsigned char* u = (const unsigned char*)b;
    if (blob_problem(u ? u : (const unsigned char*)"", u ? n : 0, why, sizeof why)) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: %s", why);
        return fmi2Error;
    }
    size_t skip = BLOB_HEADER + (size_t)get_le(u + 12, 2) + (size_t)get_le(u + 14, 2);
    fmi2FMUstate inner_state = NULL;
    fmi2Status status = CHECKED(s, INNER(fmi2DeSerializeFMUstate)(
        s->inner, (const fmi2Byte*)(u + skip), n - skip, &inner_state));
    if (status > fmi2Warning || !inner_state) {
        if (inner_state) INNER(fmi2FreeFMUstate)(s->inner, &inner_state);
        return status > fmi2Error ? status : fmi2Error;
    }
    ShimState* q = new_state(s, inner_state);
    if (!q) {
        INNER(fmi2FreeFMUstate)(s->inner, &inner_state);
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    *st = (fmi2FMUstate)q;
    return status;
}

/* ---- plain forwarding (pythonfmu answers these itself) -------------------------------------- */
EXPORT const char* fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char* fmi2GetVersion(void) { return "2.0"; }

#define FWD(name, params, args)                                                          \
    EXPORT fmi2Status name params {                                                      \
        GET_INSTANCE(c);                                                                 \
        return CHECKED(s, INNER(name) args);                                             \
    }

FWD(fmi2GetDirectionalDerivative, (fmi2Component c,
    const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz,
    const fmi2Real dv[], fmi2Real dz[]), (s->inner, u, nu, z, nz, dv, dz))
FWD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2Integer o[], const fmi2Real v[]), (s->inner, vr, n, o, v))
FWD(fmi2GetRealOutputDerivatives, (fmi2Component c,
    const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]),
    (s->inner, vr, n, o, v))
FWD(fmi2CancelStep, (fmi2Component c), (s->inner))
FWD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status* v),
    (s->inner, k, v))
FWD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer* v),
    (s->inner, k, v))
FWD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String* v),
    (s->inner, k, v))

/* these two write through the pointer: NULL is refused */
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) {
    GET_INSTANCE(c);
    NEED(v, "fmi2GetRealStatus", "the value pointer");
    return CHECKED(s, INNER(fmi2GetRealStatus)(s->inner, k, v));
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k,
                                       fmi2Boolean* v) {
    GET_INSTANCE(c);
    NEED(v, "fmi2GetBooleanStatus", "the value pointer");
    return CHECKED(s, INNER(fmi2GetBooleanStatus)(s->inner, k, v));
}
