/* A disk cache for precomputed tables, keyed by every parameter that shaped them.
 * A file holds its full key, so a stale file (other parameters, other format version, other
 * byte order) is told apart from a hit, and a checksum over key and payload catches
 * corruption: neither is ever trusted. Files are written to a temporary name and renamed,
 * so a crash never leaves a half-written table under the real name. */
#ifndef PEARLRIG_TABLE_CACHE_H
#define PEARLRIG_TABLE_CACHE_H

#include <stddef.h>
#include <stdint.h>

#define TABLE_CACHE_KEY_MAX 512

/* Canonical bytes of the parameters; build it with the add functions, in a fixed order. */
struct table_cache_key {
	unsigned char bytes[TABLE_CACHE_KEY_MAX];
	size_t len;
	int overflow;
};

/* Starts a key with the table kind, its format version and this machine's number layout. */
void table_cache_key_init(struct table_cache_key *key, const char *kind, uint32_t version);
void table_cache_key_add_double(struct table_cache_key *key, double value);
void table_cache_key_add_u64(struct table_cache_key *key, uint64_t value);

/* 64-bit FNV-1a (Fowler–Noll–Vo), also the file-name hash. */
uint64_t table_cache_fnv1a(const void *data, size_t len, uint64_t hash);

/* "<dir>/<kind>-<16 hex digits>.bin" into path. Returns 0 or -ENAMETOOLONG. */
int table_cache_path(const char *dir, const char *kind, const struct table_cache_key *key,
		     char *path, size_t path_len);

/* Read exactly payload_len bytes. Returns 0; -ENOENT (no file); -ESTALE (the file is for other
 * parameters); -EBADMSG (truncated, wrong size, bad checksum); -EIO; -EINVAL (key overflow). */
int table_cache_load(const char *dir, const char *kind, const struct table_cache_key *key,
		     void *payload, size_t payload_len);

/* Write atomically, creating dir (and its parents) as needed. Returns 0 or negative errno. */
int table_cache_store(const char *dir, const char *kind, const struct table_cache_key *key,
		      const void *payload, size_t payload_len);

#endif
