// Reads the GLB files fauna writes (one mesh, one indexed triangle
// primitive, tightly packed accessors): POSITION, NORMAL, COLOR_0, _STIFFNESS.

const COMPONENTS = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };
const ARRAYS = { 5121: Uint8Array, 5123: Uint16Array, 5125: Uint32Array, 5126: Float32Array };

export function parseGlb(buffer) {
  const view = new DataView(buffer);
  if (view.getUint32(0, true) !== 0x46546c67) throw new Error('not a GLB file');
  const jsonLength = view.getUint32(12, true);
  const json = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 20, jsonLength)));
  const binStart = 20 + jsonLength + 8;
  const accessor = (index) => {
    if (index === undefined) return null;
    const a = json.accessors[index];
    const bufferView = json.bufferViews[a.bufferView];
    const Array = ARRAYS[a.componentType];
    const start = binStart + (bufferView.byteOffset || 0) + (a.byteOffset || 0);
    const length = a.count * COMPONENTS[a.type];
    return new Array(buffer.slice(start, start + length * Array.BYTES_PER_ELEMENT));
  };
  const primitive = json.meshes[0].primitives[0];
  const at = primitive.attributes;
  return {
    positions: accessor(at.POSITION),
    normals: accessor(at.NORMAL),
    colors: accessor(at.COLOR_0),
    stiffness: accessor(at._STIFFNESS),
    indices: Uint32Array.from(accessor(primitive.indices)),
  };
}
