#include "table_cache.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static const char table_cache_magic[8] = { 'P', 'R', 'L', 'T', 'A', 'B', 'L', '1' };

static void key_add_bytes(struct table_cache_key *key, const void *data, size_t len)
{
	if (key->len + len > sizeof(key->bytes)) {
		key->overflow = 1;
		return;
	}
	memcpy(key->bytes + key->len, data, len);
	key->len += len;
}

void table_cache_key_init(struct table_cache_key *key, const char *kind, uint32_t version)
{
	const double layout_probe = 1.0 / 3.0; /* differs across byte orders and formats */
	const uint32_t sizes = (uint32_t)(sizeof(double) | sizeof(long) << 8);

	memset(key, 0, sizeof(*key));
	key_add_bytes(key, kind, strlen(kind) + 1);
	key_add_bytes(key, &version, sizeof(version));
	key_add_bytes(key, &layout_probe, sizeof(layout_probe));
	key_add_bytes(key, &sizes, sizeof(sizes));
}

void table_cache_key_add_double(struct table_cache_key *key, double value)
{
	if (value == 0.0)
		value = 0.0; /* −0 and +0 build the same table */
	key_add_bytes(key, &value, sizeof(value));
}

void table_cache_key_add_u64(struct table_cache_key *key, uint64_t value)
{
	key_add_bytes(key, &value, sizeof(value));
}

uint64_t table_cache_fnv1a(const void *data, size_t len, uint64_t hash)
{
	const unsigned char *p = data;

	for (size_t i = 0; i < len; i++) {
		hash ^= p[i];
		hash *= 0x100000001b3ULL;
	}
	return hash;
}

#define FNV_OFFSET 0xcbf29ce484222325ULL

int table_cache_path(const char *dir, const char *kind, const struct table_cache_key *key,
		     char *path, size_t path_len)
{
	uint64_t h = table_cache_fnv1a(key->bytes, key->len, FNV_OFFSET);
	int n = snprintf(path, path_len, "%s/%s-%016llx.bin", dir, kind, (unsigned long long)h);

	return n < 0 || (size_t)n >= path_len ? -ENAMETOOLONG : 0;
}

struct cache_header {
	char magic[8];
	uint64_t key_len;
	uint64_t payload_len;
};

int table_cache_load(const char *dir, const char *kind, const struct table_cache_key *key,
		     void *payload, size_t payload_len)
{
	char path[4096];
	unsigned char stored_key[TABLE_CACHE_KEY_MAX];
	struct cache_header h;
	uint64_t sum, stored_sum;
	int ret;
	FILE *f;

	if (key->overflow)
		return -EINVAL;
	ret = table_cache_path(dir, kind, key, path, sizeof(path));
	if (ret)
		return ret;
	f = fopen(path, "rb");
	if (!f)
		return errno == ENOENT ? -ENOENT : -EIO;

	ret = -EBADMSG;
	if (fread(&h, sizeof(h), 1, f) != 1 || memcmp(h.magic, table_cache_magic, 8) != 0 ||
	    h.key_len > sizeof(stored_key))
		goto out_close;
	if (fread(stored_key, 1, h.key_len, f) != h.key_len)
		goto out_close;
	if (h.key_len != key->len || memcmp(stored_key, key->bytes, key->len) != 0) {
		ret = -ESTALE;
		goto out_close;
	}
	if (h.payload_len != payload_len || fread(payload, 1, payload_len, f) != payload_len ||
	    fread(&stored_sum, sizeof(stored_sum), 1, f) != 1 || fgetc(f) != EOF)
		goto out_close;
	sum = table_cache_fnv1a(&h, sizeof(h), FNV_OFFSET);
	sum = table_cache_fnv1a(stored_key, h.key_len, sum);
	sum = table_cache_fnv1a(payload, payload_len, sum);
	ret = sum == stored_sum ? 0 : -EBADMSG;
out_close:
	fclose(f);
	return ret;
}

/* mkdir -p */
static int make_dirs(const char *dir)
{
	char path[4096];
	size_t len = strlen(dir);

	if (len == 0 || len >= sizeof(path))
		return -ENAMETOOLONG;
	memcpy(path, dir, len + 1);
	for (char *p = path + 1; *p; p++) {
		if (*p != '/')
			continue;
		*p = '\0';
		if (mkdir(path, 0755) != 0 && errno != EEXIST)
			return -errno;
		*p = '/';
	}
	if (mkdir(path, 0755) != 0 && errno != EEXIST)
		return -errno;
	return 0;
}

int table_cache_store(const char *dir, const char *kind, const struct table_cache_key *key,
		      const void *payload, size_t payload_len)
{
	char path[4096], tmp[4200];
	struct cache_header h;
	uint64_t sum;
	int ret;
	FILE *f;

	if (key->overflow)
		return -EINVAL;
	ret = make_dirs(dir);
	if (ret)
		return ret;
	ret = table_cache_path(dir, kind, key, path, sizeof(path));
	if (ret)
		return ret;
	snprintf(tmp, sizeof(tmp), "%s.tmp%ld", path, (long)getpid());

	memset(&h, 0, sizeof(h));
	memcpy(h.magic, table_cache_magic, 8);
	h.key_len = key->len;
	h.payload_len = payload_len;
	sum = table_cache_fnv1a(&h, sizeof(h), FNV_OFFSET);
	sum = table_cache_fnv1a(key->bytes, key->len, sum);
	sum = table_cache_fnv1a(payload, payload_len, sum);

	f = fopen(tmp, "wb");
	if (!f)
		return -errno;
	if (fwrite(&h, sizeof(h), 1, f) != 1 || fwrite(key->bytes, 1, key->len, f) != key->len ||
	    fwrite(payload, 1, payload_len, f) != payload_len ||
	    fwrite(&sum, sizeof(sum), 1, f) != 1) {
		ret = -EIO;
		fclose(f);
		goto out_unlink;
	}
	if (fclose(f) != 0) {
		ret = -EIO;
		goto out_unlink;
	}
	if (rename(tmp, path) != 0) {
		ret = -errno;
		goto out_unlink;
	}
	return 0;
out_unlink:
	unlink(tmp);
	return ret;
}
